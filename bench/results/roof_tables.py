"""The roof network's tables (docs/results.md, "The shipped models on the validation split"), on a split of a prepared dataset.

    python -m bench.results.roof_tables --data data/roofgraph --split val --out runs/roof_tables

Runs ``engine evaluate`` twice, with the label masks and with the roof
network's automatic masks (10,000 points, seed 0, the bundled models unless
given, one refinement step so that both the start and its refinement are
scored), writes both reports (metrics_label.json, metrics_network.json) and
prints the markdown tables, the automatic masks' IoU against the labels, and
the speed figures: the roof network's CPU time per image (batch of one, both
passes of an automatic mask) and a whole in-process ``reconstruct`` of the
bundled example without a mask.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

ROW_NAMES = {"flat_roof": "flat roof", "hip": "hip prior", "start": "predicted height field alone (`--steps 0`)",
             "model": "predicted field + refinement (`--steps 1`)", "oracle_field": "oracle height field (the true field)"}


def table(report: dict, default_row: str) -> str:
    """The report's rows as markdown; ``default_row`` (start or model) is marked as what reconstruct does."""
    lines = ["| rows | F@0.001 | CD x 10^-3 | F@0.02 |", "| --- | --- | --- | --- |"]
    for key in ("flat_roof", "hip", "start", "model", "oracle_field"):
        if key in report:
            m = report[key]
            name = ROW_NAMES[key] + (" (**the default**)" if key == default_row else "")
            lines.append(f"| {name} | {m['f_0.001']:.3f} | {m['cd'] * 1e3:.3f} | {m['f_0.02']:.3f} |")
    return "\n".join(lines)


def speed() -> dict:
    import numpy as np
    import torch

    from engine.core.imaging import letterbox_image, letterbox_mask, read_image
    from engine.pipeline import reconstruct
    from engine.roof.reading import centre_buildings, read_roofs
    from engine.nets.checkpoints import load_roofnet

    roofnet = load_roofnet(None)
    image = read_image(REPO / "examples" / "l_house.jpg")
    square, _ = letterbox_image(image)

    def automatic():  # what reconstruct does without a mask: find it (two reads), then read the roof with it
        (found,) = centre_buildings(roofnet, [image])
        read_roofs(roofnet, [square], [letterbox_mask(found.mask)])

    def given():
        read_roofs(roofnet, [square], [np.ones(square.shape[:2], bool)])

    automatic()  # warm-up
    timings = {}
    for label, run in (("roof_network_given_mask_s", given), ("roof_network_automatic_mask_s", automatic)):
        started = time.process_time(), time.perf_counter()
        for _ in range(5):
            run()
        timings[label] = {"cpu": (time.process_time() - started[0]) / 5, "wall": (time.perf_counter() - started[1]) / 5}
    reconstruct(REPO / "examples" / "l_house.jpg")  # warm-up
    started = time.perf_counter()
    reconstruct(REPO / "examples" / "l_house.jpg")
    timings["reconstruct_without_mask_wall_s"] = time.perf_counter() - started
    timings["torch_threads"] = torch.get_num_threads()
    return timings


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/roofgraph")
    parser.add_argument("--split", default="val")
    parser.add_argument("--limit", type=int)
    parser.add_argument("--checkpoint", help="the refinement (default: the bundled model)")
    parser.add_argument("--roof-checkpoint", help="the roof network (default: the bundled one)")
    parser.add_argument("--out", default="runs/roof_tables")
    args = parser.parse_args(argv)

    from engine.training.evaluate import evaluate
    from engine.core.files import atomic_path
    from engine.nets.checkpoints import load_model

    refinement, _ = load_model(args.checkpoint)
    default_row = "start" if refinement.config.sampler_steps == 0 else "model"

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for masks in ("label", "network"):
        report = evaluate(args.data, args.checkpoint, args.split, args.limit, steps=1,
                          roof_checkpoint=args.roof_checkpoint, masks=masks, progress=False)
        with atomic_path(out / f"metrics_{masks}.json") as temporary:
            temporary.write_text(json.dumps(report, indent=1))
        s = report["settings"]
        print(f"\n{masks} masks: {report['buildings']} {args.split} buildings, {s['points']} points, "
              f"{s['sampler']} {s['steps']} steps, seed {s['seed']}, {s['seconds']} s")
        print(table(report, default_row))
        if "mask_iou" in report:
            print(f"mask IoU against the labels (letterboxed): mean {report['mask_iou']['mean']:.3f}, "
                  f"10th percentile {report['mask_iou']['p10']:.3f}")
    print("\nspeed:", json.dumps(speed(), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
