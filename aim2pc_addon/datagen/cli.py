"""``python -m aim2pc_addon.datagen``: generate a training set in headless Blender, or export modelled buildings.

    python -m aim2pc_addon.datagen --count N --out DIR [--seed K] [--workers W] [--roofs gable,hip,...]
        [--footprints rectangle,L,...] [--gsd MIN MAX] [--eave MIN MAX] [--pitch MIN MAX] [--off-nadir [MIN] MAX]
        [--off-nadir-azimuth MIN MAX] [--orthorectify] [--points 10000] [--samples 16] [--threads T] [--jsonl]
    python -m aim2pc_addon.datagen --from-blend FILE --out DIR [--objects A B] [--gsd G] [--margin PX] ...

Building i of a run with seed K is ``synK_<i>`` drawn from its own seed (run seed, i), so
the files do not depend on the number of workers or on resuming. The run
splits the unfinished buildings over ``--workers`` separate processes (this
same entry in worker mode), each rendering with ``--threads`` Cycles threads.
A re-run skips finished buildings; a building that fails is recorded in
``DIR/failures.json`` with its reason and the others go on. ``DIR/run.json``
keeps the settings (a re-run with other settings is refused), and
``DIR/summary.json`` the counts and the throughput. ``--jsonl`` prints one JSON
line per finished building (what the add-on's panel reads) instead of a bar.
"""
from __future__ import annotations

import argparse
import collections
import importlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ..common.bridge import engine

REPOSITORY_ROOT = str(Path(__file__).resolve().parents[2])  # holds aim2pc_addon/ and engine/
RUN_VERSION = 4  # 2: sloped roofs show tile courses (spec.course_m); 3: flat roofs carry plant (spec.plant);
# 4: an off-nadir view's label, OBJ and points are the building as the view shows it (render.as_seen)
NADIR_SAME_SINCE = 3  # a nadir run of this version or later makes the files this version makes


# What the generator imports beyond bpy and its numpy: the engine's file writers (PLY) and the progress bar.
PACKAGES = ("plyfile", "tqdm")


def missing_packages() -> str:
    """One line saying what to install where the generator's packages do not import ('' when they all do)."""
    from ..common.deps import REQUIREMENTS

    missing = []
    for name in PACKAGES:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if not missing:
        return ""
    pins = " ".join(f"'{REQUIREMENTS[name]}'" for name in missing)  # quoted: a shell reads > as a redirect
    return (f"python -m aim2pc_addon.datagen needs {', '.join(missing)} beside bpy: pip install {pins} "
            f"(or pip install -r requirements.txt, everything the engine uses)")


class UsageError(Exception):
    """Bad arguments, told in one line."""


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--out", required=True, help="output folder (RoofGraphDataset layout plus masks/, points/, meta/)")
    parser.add_argument("--count", type=int, help="how many procedural buildings the folder should hold")
    parser.add_argument("--seed", type=int, default=0, help="run seed (0)")
    parser.add_argument("--workers", type=int, default=1, help="separate worker processes (1)")
    parser.add_argument("--threads", type=int, default=0, help="Cycles threads per worker (0: cores / workers)")
    parser.add_argument("--roofs", default=",".join(engine("data.synthetic").ROOFS), help="roof types to draw from")
    parser.add_argument("--footprints", default=",".join(engine("data.synthetic").FOOTPRINTS),
                        help="footprint shapes to draw from")
    parser.add_argument("--gsd", type=float, nargs="+", metavar="M_PER_PX",
                        help="ground sampling distance: MIN MAX to draw from (0.05 0.5), or one value")
    parser.add_argument("--eave", type=float, nargs=2, metavar=("MIN", "MAX"), help="eave heights in metres (3 20)")
    parser.add_argument("--pitch", type=float, nargs=2, metavar=("MIN", "MAX"), help="roof pitch in degrees (15 45)")
    parser.add_argument("--off-nadir", type=float, nargs="+", metavar="DEG",
                        help="tilt of the view from straight down: MAX (drawn from 0), MIN MAX, or one value twice "
                             "(0: nadir)")
    parser.add_argument("--off-nadir-azimuth", type=float, nargs="+", metavar="DEG",
                        help="where the tilted camera is, seen from the building, clockwise from north: MIN MAX "
                             "(0 360), or one value")
    parser.add_argument("--sun-elevation", type=float, nargs="+", metavar="DEG",
                        help="the sun's elevation in degrees: MIN MAX to draw from (20 70), or one value")
    parser.add_argument("--sun-azimuth", type=float, nargs="+", metavar="DEG",
                        help="the sun's azimuth, degrees clockwise from north: MIN MAX (0 360), or one value")
    parser.add_argument("--whole-shadow", action="store_true",
                        help="grow each crop on the shadow side until the whole cast shadow is in view")
    parser.add_argument("--orthorectify", action="store_true",
                        help="with --off-nadir: resample each tilted view onto the ground, as an orthophoto is (roofs "
                             "lean off their footprints by height x tan(tilt)); footprints/ holds the outlines")
    parser.add_argument("--points", type=int, default=10000, help="points sampled per building (10000)")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples of the view (16, no denoiser)")
    parser.add_argument("--from-blend", metavar="FILE", help="export mesh objects of this .blend instead of generating")
    parser.add_argument("--objects", nargs="+", help="with --from-blend: object names (default: every mesh)")
    parser.add_argument("--scene", help="with --from-blend: the scene to render (default: the file's active one)")
    parser.add_argument("--margin", type=int, default=16, help="with --from-blend: pixels around the footprint (16)")
    parser.add_argument("--jsonl", action="store_true", help="one JSON line per building on stdout, no progress bar")
    parser.add_argument("--worker", metavar="INDICES", help=argparse.SUPPRESS)  # internal: this process renders these
    return parser


def _pair(values, default, what):
    if values is None:
        return default
    if len(values) == 1:
        values = [values[0], values[0]]
    if len(values) != 2 or not 0 <= values[0] <= values[1]:
        raise UsageError(f"--{what} takes MIN MAX with 0 <= MIN <= MAX (got {' '.join(map(str, values))})")
    return (float(values[0]), float(values[1]))


def options_of(args):
    synthetic = engine("data.synthetic")
    defaults = synthetic.Options()
    tilt = (0.0, args.off_nadir[0]) if args.off_nadir and len(args.off_nadir) == 1 else \
        _pair(args.off_nadir, (0.0, 0.0), "off-nadir")
    try:
        return synthetic.Options(
            roofs=tuple(r.strip() for r in args.roofs.split(",") if r.strip()),
            footprints=tuple(f.strip() for f in args.footprints.split(",") if f.strip()),
            gsd_m=_pair(args.gsd, defaults.gsd_m, "gsd"), eave_m=_pair(args.eave, defaults.eave_m, "eave"),
            pitch_deg=_pair(args.pitch, defaults.pitch_deg, "pitch"),
            off_nadir_min_deg=tilt[0], off_nadir_deg=tilt[1],
            off_nadir_azimuth_deg=_pair(args.off_nadir_azimuth, defaults.off_nadir_azimuth_deg, "off-nadir-azimuth"),
            sun_elevation_deg=_pair(args.sun_elevation, defaults.sun_elevation_deg, "sun-elevation"),
            sun_azimuth_deg=_pair(args.sun_azimuth, defaults.sun_azimuth_deg, "sun-azimuth"),
            whole_shadow=bool(args.whole_shadow), orthorectify=bool(args.orthorectify))
    except engine("errors").EngineError as error:
        raise UsageError(str(error)) from None


def settings_of(args) -> dict:
    """What a run's files depend on: a resume must use the same."""
    from dataclasses import asdict

    return {"version": RUN_VERSION, "seed": args.seed, "points": args.points, "samples": args.samples,
            "options": json.loads(json.dumps(asdict(options_of(args))))}


# ---------------------------------------------------------------- one worker process

def emit(record: dict) -> None:
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


def one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return f"{type(error).__name__}: {text}"[:300]


def generate_one(args, options, index: int) -> dict:
    import bpy  # noqa: F401 - the worker is a Blender process

    from . import dataset, layout, scene

    synthetic = engine("data.synthetic")
    name = synthetic.building_name(args.seed, index)
    spec = synthetic.sample_spec(synthetic.building_seed(args.seed, index), options, name=name)
    building = scene.build_scene(spec)
    frame = dataset.Frame.from_crop(gsd=spec.gsd_m, **spec.crop)
    return layout.write_building(bpy.context.scene, building, frame, args.out, name,
                                 synthetic.meta_record(spec, args.points, args.samples), points=args.points,
                                 samples=args.samples, seed=spec.seed, threads=args.threads,
                                 tilt_deg=spec.off_nadir_deg, tilt_azimuth_deg=spec.off_nadir_azimuth_deg,
                                 rectify=options.orthorectify)


def remove_partial(out: str, name: str) -> None:
    """Remove the files a failed building had written, so prepare never sees half a building."""
    from .layout import PARTS

    for part in PARTS:
        for path in Path(out, part).glob(f"{name}.*"):
            if path.is_file():
                path.unlink()


def run_worker(args) -> int:
    options = options_of(args)
    signal.signal(signal.SIGTERM, _interrupt)  # stopped by the run: clean up the building in progress
    for index in [int(i) for i in args.worker.split(",") if i]:
        name = engine("data.synthetic").building_name(args.seed, index)
        started, cpu = time.monotonic(), time.process_time()  # process time counts Cycles' threads too
        try:
            generate_one(args, options, index)
            emit({"name": name, "status": "done", "seconds": round(time.monotonic() - started, 2),
                  "cpu_seconds": round(time.process_time() - cpu, 2)})
        except KeyboardInterrupt:
            remove_partial(args.out, name)
            raise
        except Exception as error:  # noqa: BLE001 - one failed building is recorded, the others go on
            remove_partial(args.out, name)
            emit({"name": name, "status": "failed", "reason": one_line(error),
                  "seconds": round(time.monotonic() - started, 2)})
    return 0


# ---------------------------------------------------------------- the run

def worker_command(argv: list[str]) -> list[str]:
    """How to start this entry again in a new process: the bpy module's Python, or the Blender binary."""
    import bpy

    binary = bpy.app.binary_path
    if binary and os.path.basename(binary).lower().startswith("blender"):
        expression = (f"import sys; sys.path.insert(0, {REPOSITORY_ROOT!r}); "
                      f"from aim2pc_addon.datagen.cli import main; sys.exit(main({argv!r}))")
        return [binary, "--background", "--factory-startup", "--python-exit-code", "1", "--python-expr", expression]
    return [sys.executable, "-m", "aim2pc_addon.datagen", *argv]


def worker_environment() -> dict:
    """The parent's module search path (less Blender's own folders, which Blender adds itself), so a worker
    finds this repository and the engine's packages wherever the add-on found them."""
    import bpy

    # Blender's scripts and bundled Python: the add-on's package folders (under USER/extensions) stay.
    own = tuple(os.path.join(os.path.abspath(folder), "")
                for folder in (*bpy.utils.script_paths(), bpy.utils.resource_path("LOCAL")))
    environment = dict(os.environ)
    paths = [REPOSITORY_ROOT] + [p for p in sys.path if p and os.path.isdir(p)
                                 and not os.path.join(os.path.abspath(p), "").startswith(own)]
    environment["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return environment


def forwarded(args) -> list[str]:
    """The arguments a worker needs to make the same buildings as this run."""
    argv = ["--out", args.out, "--seed", str(args.seed), "--roofs", args.roofs, "--footprints", args.footprints,
            "--points", str(args.points), "--samples", str(args.samples), "--threads", str(args.threads)]
    argv += [flag for flag, on in (("--whole-shadow", args.whole_shadow), ("--orthorectify", args.orthorectify)) if on]
    for flag, values in (("--gsd", args.gsd), ("--eave", args.eave), ("--pitch", args.pitch),
                         ("--sun-elevation", args.sun_elevation), ("--sun-azimuth", args.sun_azimuth),
                         ("--off-nadir", args.off_nadir), ("--off-nadir-azimuth", args.off_nadir_azimuth)):
        if values:
            argv += [flag, *map(str, values)]
    return argv


def same_run(earlier, settings: dict) -> bool:
    """Whether a folder's run.json (``earlier``) makes the files ``settings`` makes: the same settings, or a
    nadir run of an older version whose files this one still makes alike."""
    if isinstance(earlier, dict) and isinstance(earlier.get("options"), dict):  # runs before these options existed
        earlier = {**earlier, "options": {"whole_shadow": False, "sun_azimuth_deg": [0.0, 360.0],
                                          "orthorectify": False, "off_nadir_min_deg": 0.0,
                                          "off_nadir_azimuth_deg": [0.0, 360.0], **earlier["options"]}}
    if earlier == settings:
        return True
    return (isinstance(earlier, dict) and settings["options"]["off_nadir_deg"] == 0
            and isinstance(earlier.get("version"), int) and NADIR_SAME_SINCE <= earlier["version"] < RUN_VERSION
            and {**earlier, "version": RUN_VERSION} == settings)


def check_run_file(out: Path, settings: dict) -> None:
    path = out / "run.json"
    if path.is_file():
        try:
            earlier = json.loads(path.read_text())
        except ValueError:
            earlier = None
        if not same_run(earlier, settings):
            raise UsageError(f"{out} was generated with other settings (see {path}): give the same --seed, "
                             f"--points, --samples and ranges to resume, or another --out")
    else:
        engine("data.synthetic").write_json(path, settings)


def remove_stale_parts(out: Path) -> None:
    from .layout import PARTS

    for part in PARTS:
        for stale in (out / part).glob(".*.part*"):  # left by an interrupted worker
            stale.unlink(missing_ok=True)


def _interrupt(*_args):
    raise KeyboardInterrupt


def run_generation(args) -> int:
    from . import layout

    synthetic = engine("data.synthetic")
    if args.count is None or args.count < 1:
        raise UsageError("--count must be at least 1 (how many buildings the folder should hold)")
    if args.workers < 1 or args.points < 1 or args.samples < 1:
        raise UsageError("--workers, --points and --samples must be at least 1")
    if args.threads < 0:
        raise UsageError(f"--threads must be 0 (cores / workers) or more, not {args.threads}")
    settings = settings_of(args)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UsageError(f"cannot create output folder {out}: {one_line(error)}") from None
    check_run_file(out, settings)
    remove_stale_parts(out)
    started = time.monotonic()
    todo = [i for i in range(args.count) if not layout.is_finished(args.out, synthetic.building_name(args.seed, i))]
    resumed = args.count - len(todo)
    workers = min(args.workers, max(len(todo), 1))
    if not args.threads:
        args.threads = max(1, (os.cpu_count() or 1) // workers)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)  # a cancel from the panel stops the workers too
    results: queue.Queue = queue.Queue()
    processes = []
    for shard in range(workers):
        indices = todo[shard::workers]
        if not indices:
            continue
        command = worker_command(forwarded(args) + ["--worker", ",".join(map(str, indices))])
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   env=worker_environment(), cwd=REPOSITORY_ROOT)
        last_errors = collections.deque(maxlen=20)  # drained as it comes, so a full pipe never blocks a worker
        errors_reader = threading.Thread(target=last_errors.extend, args=(process.stderr,), daemon=True)
        errors_reader.start()
        processes.append((process, indices, (errors_reader, last_errors)))

        def read(process=process):
            for line in process.stdout:
                if line.startswith("{"):
                    try:
                        results.put(json.loads(line))
                    except ValueError:
                        pass
            results.put({"status": "exited", "pid": process.pid})

        threading.Thread(target=read, daemon=True).start()

    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="datagen", unit="building", disable=args.jsonl, file=sys.stderr)
    done, failures, finished_workers, seen, cpu_seconds = 0, {}, 0, set(), 0.0
    if args.jsonl:
        emit({"status": "started", "total": args.count, "todo": len(todo), "resumed": resumed})
    try:
        while finished_workers < len(processes):
            record = results.get()
            if record["status"] == "exited":
                finished_workers += 1
                continue
            seen.add(record["name"])
            if record["status"] == "done":
                done += 1
                cpu_seconds += record["cpu_seconds"]
            else:
                failures[record["name"]] = record["reason"]
                bar.write(f"failed {record['name']}: {record['reason']}")
            bar.update(1)
            if args.jsonl:
                emit({**record, "finished": done + len(failures), "todo": len(todo)})
    except KeyboardInterrupt:
        for process, _, _ in processes:
            process.terminate()
        raise
    finally:
        bar.close()
        for process, indices, (errors_reader, last_errors) in processes:
            process.wait()
            errors_reader.join(timeout=5)
            if process.returncode:
                reason = f"worker exited with status {process.returncode}: " + \
                         " ".join(" ".join(last_errors).split()[-40:])
                for index in indices:
                    name = synthetic.building_name(args.seed, index)
                    if name not in seen:
                        failures[name] = reason
    seconds = time.monotonic() - started
    synthetic.write_json(out / "failures.json", {name: failures[name] for name in sorted(failures)})
    summary = {"count": args.count, "generated": done, "resumed": resumed, "failed": len(failures),
               "workers": workers, "threads": args.threads, "seconds": round(seconds, 2),
               "buildings_per_minute": round(60.0 * done / seconds, 3) if done else 0.0,
               # what a building costs whatever else the machine runs: CPU seconds of its worker
               "cpu_seconds_per_building": round(cpu_seconds / done, 2) if done else None}
    synthetic.write_json(out / "summary.json", summary)
    print(f"generated {done} buildings ({resumed} already there, {len(failures)} failed) in {seconds:.0f} s "
          f"with {workers} worker(s): {summary['buildings_per_minute']:.2f} per minute -> {out}", file=sys.stderr)
    for name in sorted(failures)[:10]:
        print(f"  failed {name}: {failures[name]}", file=sys.stderr)
    return 0 if not failures else 1


def run_export(args) -> int:
    """Export mesh objects of a saved .blend (what the panel's Export runs, in its own process)."""
    import bpy

    from . import layout

    if not os.path.isfile(args.from_blend):
        raise UsageError(f"--from-blend: no such file {args.from_blend}")
    gsd = _pair(args.gsd, (0.05, 0.05), "gsd")[0]
    low, high = engine("settings").GSD_RANGE
    if not low <= gsd <= high:
        raise UsageError(f"--gsd must be {low:g}..{high:g} metres per pixel of the rendered view, not {gsd:g}")
    if args.margin < 0:
        raise UsageError(f"--margin must be 0 or more pixels, not {args.margin}")
    bpy.ops.wm.open_mainfile(filepath=args.from_blend)
    scene = bpy.data.scenes.get(args.scene) if args.scene else bpy.context.scene
    if scene is None:
        raise UsageError(f"--scene: {args.from_blend} has no scene {args.scene!r}")
    if bpy.context.window is not None and bpy.context.window.scene != scene:
        bpy.context.window.scene = scene
    names = args.objects or [o.name for o in scene.objects if o.type == "MESH"]
    failures = {}
    for position, object_name in enumerate(names):
        obj = scene.objects.get(object_name)
        try:
            if obj is None or obj.type != "MESH":
                raise ValueError(f"{object_name} is not a mesh object of scene {scene.name}")
            record = layout.export_object(scene, obj, args.out, gsd, args.margin, args.samples, args.points)
            status = {"name": record["name"], "status": "done"}
        except Exception as error:  # noqa: BLE001 - one unusable building skips only itself
            failures[object_name] = one_line(error)
            status = {"name": object_name, "status": "failed", "reason": failures[object_name]}
        if args.jsonl:
            emit({**status, "finished": position + 1, "todo": len(names)})
    print(f"exported {len(names) - len(failures)} of {len(names)} object(s) to {args.out}", file=sys.stderr)
    for name, reason in failures.items():
        print(f"  failed {name}: {reason}", file=sys.stderr)
    return 0 if not failures else 1


def run(args) -> int:
    """What the arguments ask for: a worker's share of a generation, an export of a .blend's objects or a
    generation."""
    if args.worker is not None:
        return run_worker(args)
    if args.from_blend:
        return run_export(args)
    return run_generation(args)


def main(argv=None) -> int:
    parser = add_arguments(argparse.ArgumentParser(prog="python -m aim2pc_addon.datagen",
                                                   description="Make training buildings in headless Blender."))
    args = parser.parse_args(argv)
    missing = missing_packages()
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        return 2
    return engine("cli").exit_status(lambda: run(args), UsageError,
                                     "interrupted: finished buildings are kept, a re-run resumes")
