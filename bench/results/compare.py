"""The comparison: pc2, ccd3dr and aim2pc trained with the same budget, scored on the same validation buildings.

    python -m bench.results.compare --data data/roofgraph --out runs/compare --steps 1000 --limit 24 \
        --extra "aim2pc, start t=1=runs/compare/aim2pc/model.pt:1000:8:1:1" \
                "default model=engine/models/aim2pc/aim2pc_default.pt:5500:49"

Each configuration trains for --steps steps at --batch (resumable: a re-run
continues unfinished runs and skips finished evaluations), then is evaluated
on the first --limit validation buildings with its own default sampler. Prints
a markdown table and writes it with the raw numbers to OUT/table.md and
OUT/comparison.json.
"""
import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PUBLISHED = {"pc2": (0.535, 3.172), "ccd3dr": (0.622, 2.941), "aim2pc": (0.652, 2.841)}


def engine(*args):
    subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=ROOT, check=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", default="data/roofgraph")
    parser.add_argument("--out", default="runs/compare")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--limit", type=int, default=40)
    parser.add_argument("--configs", nargs="+", default=["pc2", "ccd3dr", "aim2pc"])
    parser.add_argument("--extra", nargs="*", default=[],
                        help="more rows: NAME=CHECKPOINT[:STEPS:MINUTES[:START_T:START_NOISE]]")
    args = parser.parse_args()
    out = Path(args.out)
    rows = []
    for name in args.configs:
        run = out / name
        metrics = run / "val_metrics.json"
        if not metrics.exists():
            resume = ["--resume"] if (run / "state.pt").exists() else []
            engine("train", "--data", args.data, "--config", name, "--out", run, "--steps", args.steps,
                   "--batch", args.batch, "--validate-buildings", 0, *resume)
            engine("evaluate", "--data", args.data, "--checkpoint", run / "model.pt", "--limit", args.limit,
                   "--out", metrics)
        log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        rows.append((name, json.loads(metrics.read_text()), log[-1]["step"], log[-1]["seconds"]))
    for spec in args.extra:
        name, rest = spec.rsplit("=", 1)
        checkpoint, steps, minutes, start_t, start_noise = (rest.split(":") + [""] * 4)[:5]
        start = (["--start-t", start_t] if start_t else []) + (["--start-noise", start_noise] if start_noise else [])
        metrics = out / (re.sub(r"\W+", "_", name).strip("_") + "_val_metrics.json")
        if not metrics.exists():
            engine("evaluate", "--data", args.data, "--checkpoint", checkpoint, "--limit", args.limit, "--out", metrics,
                   *start)
        rows.append((name, json.loads(metrics.read_text()), steps, float(minutes or 0) * 60))

    lines = ["| method | F-Score@0.001 | CD x 10^-3 | F-Score@0.02 | sampler, steps | training steps | wall time |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, report, steps, seconds in rows:
        model, settings = report["model"], report["settings"]
        lines.append(f"| {name} | {model['f_0.001']:.3f} | {model['cd'] * 1e3:.3f} | {model['f_0.02']:.3f} | "
                     f"{settings['sampler']} {settings['steps']} | {steps} | {float(seconds) / 60:.0f} min |")
    first = rows[0][1]
    for key, label in (("prior", "hip-roof prior of the mask (no network)"), ("flat_roof", "flat-roof extrusion of the mask")):
        lines.append(f"| {label} | {first[key]['f_0.001']:.3f} | {first[key]['cd'] * 1e3:.3f} | "
                     f"{first[key]['f_0.02']:.3f} | - | - | - |")
    for name, (f, cd) in PUBLISHED.items():
        lines.append(f"| {name}, published (their test split) | {f:.3f} | {cd:.3f} | - | - | - | - |")
    buildings = first["buildings"]
    table = "\n".join(lines) + (f"\n\n{buildings} validation buildings, {first['settings']['points']} points, "
                                f"seed {first['settings']['seed']}.\n")
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table)
    (out / "comparison.json").write_text(json.dumps({name: report for name, report, _, _ in rows}, indent=1))


if __name__ == "__main__":
    main()
