"""Whether a batch's LoD2 solids are what their records say: flat roofs, and the solid's heights against the record.

    nice -n 19 python -m bench.results.solid_fidelity --count 100 --gsd 0.5 0.1 --out runs/solid_fidelity

For each GSD: draws a block of ``--count`` hip-roofed houses (examples/make_block.py, seed 0), runs
``python -m engine batch --mesh`` on it with the shipped models, and reads every done building's solid
(buildings/ID.solid.npz) beside its record (buildings/ID.json). Prints the share of flat solids (a roof rising
less than 0.3 m above its lowest wall top) and the solid's base (its ground face), eave (its lowest roof vertex,
where the walls end) and top (its highest roof vertex) minus the record's base, eave and top heights: the
largest difference and how many solids are within 10 cm of their recorded top. ``--batch`` reads an existing
batch folder instead of drawing and running one.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FLAT_RISE_M = 0.3  # a roof rising less than this above its walls is flat
TOP_WITHIN_M = 0.10


def solid_differences(folder: Path) -> list[dict]:
    """Each done building of a batch folder: its solid's rise, and its base, eave and top minus its record's."""
    from engine.lod2.solid import load_solid, solid_heights

    rows = []
    for entry in json.loads((folder / "manifest.json").read_text())["buildings"]:
        if entry["status"] != "done":
            continue
        solid = load_solid(folder / f"buildings/{entry['id']}.solid.npz")
        base, eave, top = solid_heights(solid)
        rows.append({"id": entry["id"], "rise": top - eave, "flat_fallback": bool(solid.flat_fallback),
                     "base": base - entry["base_height"], "eave": eave - entry["eave_height"],
                     "top": top - entry["top_height"]})
    return rows


def summary(rows: list[dict]) -> str:
    flat = sum(row["rise"] < FLAT_RISE_M for row in rows)
    fallback = sum(row["flat_fallback"] for row in rows)
    within = sum(abs(row["top"]) <= TOP_WITHIN_M for row in rows)
    worst = {key: max((row[key] for row in rows), key=abs) for key in ("base", "eave", "top")}
    return (f"{len(rows)} solids: {flat} flat ({flat / len(rows):.0%}; {fallback} flat fallbacks); "
            f"{within} of {len(rows)} within {TOP_WITHIN_M * 100:.0f} cm of their recorded top; "
            f"worst solid - record: base {worst['base']:+.3f} m, eave {worst['eave']:+.3f} m, top {worst['top']:+.3f} m")


def run_block(out: Path, count: int, gsd: float, workers: int | None) -> Path:
    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block

    made = make_block(out / "input", count=count, gsd=gsd)
    command = [sys.executable, "-m", "engine", "batch", "--image", made["tif"], "--footprints", made["geojson"],
               "--out", str(out / "batch"), "--mesh", "--quiet"]
    subprocess.run(command + (["--workers", str(workers)] if workers else []), check=True, cwd=REPO)
    return out / "batch"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--gsd", type=float, nargs="+", default=[0.5, 0.1], help="metres per pixel, one block each")
    parser.add_argument("--out", default="runs/solid_fidelity")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--batch", nargs="+", help="read these batch folders instead")
    args = parser.parse_args(argv)
    folders = [Path(folder) for folder in args.batch] if args.batch else \
        [run_block(Path(args.out) / f"gsd_{gsd:g}", args.count, gsd, args.workers) for gsd in args.gsd]
    for folder in folders:
        rows = solid_differences(folder)
        (folder / "solid_fidelity.json").write_text(json.dumps(rows, indent=1))
        print(f"{folder}: {summary(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
