"""Kill a block run at random moments (SIGINT, SIGTERM, SIGKILL), resume it, and compare it with an
uninterrupted run.

    nice -n 10 python -m bench.robustness.kill_resume --kills 20

Draws a small synthetic block (examples/make_block.py: a GeoTIFF and its GeoJSON footprints) in a scratch
folder and runs ``python -m engine batch`` over it once, uninterrupted. Then, in another folder, it starts
the same command again and again and kills each run after a random delay (up to the uninterrupted run's
time) with a random one of the three signals: SIGINT to the run's process group, as Ctrl-C does, SIGTERM or
SIGKILL to the run's process, as ``kill`` does. After each kill it checks that no file there is
half-written (every file under its final name reads whole, and every building record in OUT/buildings
matches its files' sizes and sha256) and that no process of the run is left. After the given number of
kills (runs that finished before their kill do not count, nor those that exit 0 although signalled) it resumes the run to the end and compares the
two folders: every file byte for byte, the manifests without their timing fields (``seconds``,
``resumed``), and no temporary (``.part``) or staging file left. It prints the runs, the kills by signal,
the mismatches and the half-written files found, and exits 1 if any check failed. Kill delays are drawn
up to the uninterrupted run's time, and once a resumed run has finished before its kill, up to that run's.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGKILL": signal.SIGKILL}
TIMING_FIELDS = ("seconds", "resumed")  # what differs between an uninterrupted and a resumed run's manifest


def make_test_block(folder: Path, count: int) -> dict:
    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block

    return make_block(folder, count=count)


def batch_command(block: dict, out: Path, points: int, workers: int, batch_size: int) -> list[str]:
    return [sys.executable, "-m", "engine", "batch", "--image", block["tif"], "--footprints", block["geojson"],
            "--out", str(out), "--points", str(points), "--workers", str(workers), "--batch-size",
            str(batch_size), "--quiet"]


def run_to_end(command: list[str]) -> float:
    """Run a batch to its end; its wall time (s)."""
    started = time.monotonic()
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"batch exited {done.returncode}: {done.stderr[-2000:]}")
    return time.monotonic() - started


def group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def kill_run(command: list[str], signal_name: str, moment) -> dict:
    """Start a batch in a session of its own and send it ``signal_name`` at ``moment``: a delay in seconds,
    or a function of nothing that says when (polled). Returns how it went: whether it was still running
    when signalled, its exit status, its stderr, and whether any of its processes outlived it."""
    started = time.monotonic()
    with tempfile.TemporaryFile("w+") as stderr:
        process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=stderr,
                                   start_new_session=True)
        deadline = time.monotonic() + (moment if isinstance(moment, (int, float)) else 1800)
        while process.poll() is None and time.monotonic() < deadline \
                and (isinstance(moment, (int, float)) or not moment()):
            time.sleep(0.02)
        signalled = process.poll() is None
        if signalled:
            if signal_name == "SIGINT":
                os.killpg(process.pid, signal.SIGINT)  # Ctrl-C: the whole foreground process group
            else:
                os.kill(process.pid, SIGNALS[signal_name])
        signal_at = time.monotonic()
        returncode = process.wait(timeout=600)
        after_signal = time.monotonic() - signal_at
        # A run that exits 0 although signalled ended on its own before the signal could act (or ignored it):
        # it was not killed.
        killed = signalled and returncode != 0
        waited = time.monotonic() + 60
        while group_alive(process.pid) and time.monotonic() < waited:
            time.sleep(0.05)
        orphans = group_alive(process.pid)
        if orphans:
            os.killpg(process.pid, signal.SIGKILL)
        stderr.seek(0)
        return {"killed": killed, "signalled": signalled, "signal": signal_name, "returncode": returncode,
                "stderr": stderr.read(), "orphans": orphans, "seconds": time.monotonic() - started,
                "after_signal_s": after_signal if signalled else None}


def is_temporary(path: Path, root: Path) -> bool:
    """A file a stopped run may leave and the next run removes: an atomic write's temporary, or anything
    staged (written whole, but not yet put in place)."""
    from engine.core.files import STAGING_PREFIX

    parts = path.relative_to(root).parts
    return path.name.endswith(".part") or any(part.startswith(STAGING_PREFIX) for part in parts)


def half_written(root: Path) -> list[str]:
    """The files under ``root`` that are not whole: every file under its final name must read (PLY, LAS,
    JSON, PNG, GLB), and every building record in root/buildings must match its files."""
    import cv2
    import laspy
    import trimesh

    from engine.core.files import matches, read_ply

    problems = []
    for path in sorted(p for p in root.rglob("*") if p.is_file() and not p.name.endswith(".part")):
        try:
            if path.suffix == ".ply":
                read_ply(path)
            elif path.suffix == ".las":
                laspy.read(path)
            elif path.suffix == ".json":
                json.loads(path.read_text())
            elif path.suffix == ".png":
                assert cv2.imread(str(path)) is not None
            elif path.suffix == ".glb":
                trimesh.load(path, force="scene")
        except Exception as error:  # noqa: BLE001 - any failure to read is a half-written file
            problems.append(f"{path.relative_to(root)}: {error}")
    for path in sorted((root / "buildings").glob("*.json")) if (root / "buildings").is_dir() else []:
        try:
            entry = json.loads(path.read_text())
        except ValueError:
            continue  # counted above
        for name, facts in (entry.get("files") or {}).items():
            if not matches(root / name, facts):
                problems.append(f"{path.relative_to(root)}: {name} does not match its record")
    return problems


def compare(reference: Path, resumed: Path) -> dict:
    """Mismatches between two finished runs' folders (relative path -> why) and the temporary files left in
    the resumed one."""
    def files(root):
        return {str(p.relative_to(root)): p for p in sorted(root.rglob("*")) if p.is_file()}

    ours, theirs = files(reference), files(resumed)
    leftovers = sorted(name for name, path in theirs.items() if is_temporary(path, resumed))
    mismatches = {}
    for name in sorted(set(ours) | set(theirs)):
        if name in leftovers:
            continue
        if name not in theirs or name not in ours:
            mismatches[name] = "missing in the resumed run" if name not in theirs else "only in the resumed run"
        elif name == "manifest.json":
            a, b = (json.loads(p.read_text()) for p in (ours[name], theirs[name]))
            for field in TIMING_FIELDS:
                a.pop(field), b.pop(field)
            if a != b:
                mismatches[name] = "other content (beyond its timing fields)"
        elif ours[name].read_bytes() != theirs[name].read_bytes():
            mismatches[name] = "other bytes"
    return {"mismatches": mismatches, "leftovers": leftovers}


class FinishedFirst(RuntimeError):
    """A run to be killed in a given state (a moment that is a function, e.g. building_written) ended on its
    own first: the state was never reached, or the run ended before the signal acted. Its folder is then
    whole, and another try would find nothing left to do: the caller must start again with more work."""


def kill_and_resume(command: list[str], out: Path, kills: list, runs: list | None = None) -> dict:
    """``kills``: (signal name, when) per kill, ``when()`` giving one try's moment (kill_run). A run that ends
    before a kill at a delay is run again with the same kill; one that ends before a kill in a state (a
    moment that is a function) raises FinishedFirst, saying how. Then the run is resumed to the end. Returns
    every run's report (also appended to ``runs`` as they end) and the files found half-written after each
    kill and at the end."""
    runs, broken = runs if runs is not None else [], []
    for signal_name, when in kills:
        while True:
            moment = when()
            report = kill_run(command, signal_name, moment)
            runs.append(report)
            broken += half_written(out) if out.exists() else []
            if report["killed"]:
                break
            if callable(moment):
                how = (f"was sent {signal_name} in the state it waited for, but exited "
                       f"{report['returncode']} {report['after_signal_s']:.2f} s later" if report["signalled"] else
                       f"exited {report['returncode']} before reaching the state its {signal_name} waited for")
                raise FinishedFirst(f"run {len(runs)} {how}: it finished its work first; give it more work "
                                    f"(a larger block). Its stderr: {report['stderr'][-500:]!r}")
    run_to_end(command)
    broken += half_written(out)
    return {"runs": runs, "half_written": broken}


def building_written(out: Path, total: int | None = None, left: int = 0):
    """A moment for kill_run: once one more building record is staged in ``out`` than now, and, given the
    ``total`` of buildings the run does, while at least ``left`` of them are not staged yet. With ``left``
    over the buildings the workers have in hand at once (workers x batch size), a batch is not even begun
    when the signal goes: the run cannot finish in between, whatever the load. A run that stages past the
    state never meets it (kill_and_resume then raises FinishedFirst)."""
    from engine.core.files import STAGING_PREFIX

    staged = out / STAGING_PREFIX / "buildings"

    def count() -> int:
        return len(list(staged.glob("*.json"))) if staged.is_dir() else 0

    before = count()
    if total is None:
        return lambda: count() > before

    def reached() -> bool:
        now = count()
        return before < now <= total - left

    return reached


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--count", type=int, default=6, help="buildings in the block")
    parser.add_argument("--points", type=int, default=256)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="of the signals and delays")
    args = parser.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_kill_resume_"))
    block = make_test_block(scratch / "block", args.count)
    options = (args.points, args.workers, args.batch_size)
    reference_seconds = run_to_end(batch_command(block, scratch / "reference", *options))
    rng = random.Random(args.seed)

    limit = {"seconds": reference_seconds}  # a resumed run is shorter: the last unkilled run's time, once there

    def delay() -> float:
        if result_runs and not result_runs[-1]["killed"]:
            limit["seconds"] = result_runs[-1]["seconds"]
        return rng.uniform(0.0, limit["seconds"])

    result_runs: list = []
    kills = [(rng.choice(list(SIGNALS)), delay) for _ in range(args.kills)]
    result = kill_and_resume(batch_command(block, scratch / "killed", *options), scratch / "killed", kills,
                             result_runs)
    compared = compare(scratch / "reference", scratch / "killed")
    runs = result["runs"]
    killed = [run for run in runs if run["killed"]]
    by_signal = {name: sum(run["signal"] == name for run in killed) for name in SIGNALS}
    # Before the engine runs, Ctrl-C ends the interpreter's own start-up: quietly, before its handler is set,
    # or with a traceback through site.py, which no code of the engine can catch.
    endings = {"interrupted": 0, "quiet": 0, "start-up": 0}
    interrupted_lines = []
    for run in (run for run in killed if run["signal"] == "SIGINT"):
        lines = [line for line in run["stderr"].splitlines() if line.strip()]
        if lines == ["interrupted"] and run["returncode"] in (130, -signal.SIGINT):
            endings["interrupted"] += 1
        elif not lines and run["returncode"] == -signal.SIGINT:
            endings["quiet"] += 1
        elif '"<frozen site>"' in run["stderr"] and lines[-1] == "KeyboardInterrupt":
            endings["start-up"] += 1
        else:
            interrupted_lines.append(run)
    tracebacks = sum("Traceback" in run["stderr"] for run in killed) - endings["start-up"]
    orphans = sum(run["orphans"] for run in runs)
    print(f"block: {args.count} buildings at {args.points} points, {args.workers} workers, batches of "
          f"{args.batch_size}; uninterrupted run {reference_seconds:.1f} s (kills drawn from 0 to that)")
    print(f"runs: {len(runs) + 2} ({len(killed)} killed, {len(runs) - len(killed)} finished before their kill, "
          f"the uninterrupted one, the final resume)")
    late = [run for run in runs if run["signalled"] and not run["killed"]]
    if late:  # a long wait from the signal to the exit would be a signal ignored, not one come too late
        print(f"  of those, signalled but exited 0 (the run ended before the signal acted): {len(late)}, "
              f"{max(run['after_signal_s'] for run in late):.2f} s at most from the signal to the exit")
    print("kills by signal: " + ", ".join(f"{name} {count}" for name, count in by_signal.items()))
    print(f"mismatches with the uninterrupted run: {len(compared['mismatches'])}")
    for name, why in compared["mismatches"].items():
        print(f"  {name}: {why}")
    print(f"half-written files found (after each kill and at the end): {len(result['half_written'])}")
    for problem in result["half_written"]:
        print(f"  {problem}")
    print(f"temporary or staged files left in the final folder: {len(compared['leftovers'])}")
    print(f"processes left after a kill: {orphans}")
    print(f"SIGINT runs: {endings['interrupted']} ended with the one line 'interrupted' (status 130 or "
          f"SIGINT's), "
          f"{endings['quiet']} silently and {endings['start-up']} with a traceback in Python's own start-up "
          f"(site.py, before the engine runs), {len(interrupted_lines)} otherwise; other tracebacks in killed "
          f"runs: {tracebacks}")
    for run in interrupted_lines:
        print(f"  exit status {run['returncode']}:\n  " + run["stderr"].strip().replace("\n", "\n  ")[-1500:])
    failed = compared["mismatches"] or result["half_written"] or compared["leftovers"] or orphans \
        or interrupted_lines or tracebacks
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
