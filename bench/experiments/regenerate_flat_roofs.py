"""A generator-version-2 set brought to version 3 by rendering only its flat roofs again.

    python -m bench.experiments.regenerate_flat_roofs SOURCE DEST [--workers 2]
    python -m bench.experiments.regenerate_flat_roofs data/courses/synthetic_test data/plant/synthetic_test

Version 3 adds rooftop plant to flat roofs and changes nothing else: the plant
is drawn after every other field, and only for flat roofs, so a sloped
building of a seed is the same spec, and the same files byte for byte, in both
versions (checked on 10 buildings: docs/experiments/generated-data-study.md, "Rooftop plant"). This copies
SOURCE (a finished version-2 run) and SOURCE_prepared to DEST and
DEST_prepared, checks each sloped building's stored spec against the one
version 3 draws and rewrites its meta, removes the flat buildings, then lets
the generator and prepare resume: they make only the flat roofs. The result
is the set `python -m aim2pc_addon.datagen` with the same seed makes from
scratch, at a sixth of the cost. Re-running resumes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

from aim2pc_addon.datagen.cli import remove_partial  # removes a building's generated files
from engine.data import synthetic

NEW_OPTIONS = ("plant_m", "plant_height_m", "max_plant")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source")
    parser.add_argument("dest")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    source, dest = Path(args.source), Path(args.dest)
    prepared_source, prepared_dest = Path(f"{source}_prepared"), Path(f"{dest}_prepared")
    needed = [source / "run.json", source / "summary.json", prepared_source / "index.json"]
    if not all(path.is_file() for path in needed):
        sys.exit(f"error: {source} needs run.json and summary.json (a finished generator run) and "
                 f"{prepared_source} its prepared folder (python -m engine prepare --source {source} "
                 f"--out {prepared_source})")
    run = json.loads((source / "run.json").read_text())
    count = json.loads((source / "summary.json").read_text())["count"]
    defaults = json.loads(json.dumps(asdict(synthetic.Options())))
    if run["version"] != 2 or run["options"] != {k: v for k, v in defaults.items() if k not in NEW_OPTIONS}:
        sys.exit(f"error: {source} is not a finished version-2 run with the default ranges")
    if not dest.exists():  # the copy is made under a temporary name, so an interrupted one is made again
        final, final_prepared = dest, prepared_dest
        dest, prepared_dest = Path(f"{final}.part"), Path(f"{final_prepared}.part")
        for folder in (dest, prepared_dest):
            shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(source, dest)
        shutil.copytree(prepared_source, prepared_dest)
        for stale in ("run.json", "summary.json", "failures.json"):
            (dest / stale).unlink(missing_ok=True)
        flat = 0
        for index in range(count):
            name = synthetic.building_name(run["seed"], index)
            old = json.loads((dest / "meta" / f"{name}.json").read_text())
            spec = synthetic.sample_spec(synthetic.building_seed(run["seed"], index), name=name)
            if spec.roof == "flat":
                flat += 1
                remove_partial(str(dest), name)
                for path in (prepared_dest / "buildings").glob(f"{name}.*"):
                    path.unlink()
                continue
            new = json.loads(json.dumps(synthetic.meta_record(spec, old["points"], old["samples"])))
            if any(old.get(key) != value for key, value in new.items() if key not in ("version", "plant")):
                sys.exit(f"error: {name}'s version-3 spec differs from its version-2 one beyond the plant")
            synthetic.write_json(dest / "meta" / f"{name}.json", {**old, **new})  # old: the render's own keys
        prepared_dest.rename(final_prepared)
        dest.rename(final)
        dest, prepared_dest = final, final_prepared
        print(f"{dest}: {flat} flat roofs of {count} to render again")
    for step in (["aim2pc_addon.datagen", "--count", str(count), "--seed", str(run["seed"]), "--points",
                  str(run["points"]), "--samples", str(run["samples"]), "--workers", str(args.workers), "--out", str(dest)],
                 ["engine", "prepare", "--source", str(dest), "--out", str(prepared_dest), "--points", str(run["points"]),
                  "--workers", str(args.workers)]):
        if subprocess.run([sys.executable, "-m", *step]).returncode:
            sys.exit(f"error: python -m {step[0]} stopped (its message is above); run this again to resume")
    return 0


if __name__ == "__main__":
    sys.exit(main())
