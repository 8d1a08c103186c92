"""Where the reverse process should start: a sweep of start timestep and start noise for a checkpoint.

    python -m bench.reproduce.sweep_start --data data/roofgraph --checkpoint runs/aim2pc/model.pt --limit 16 \
        --start-t 1 2 3 5 10 --start-noise 0 1 --write-best runs/aim2pc/best.pt

Prints F-Score@0.001, CD and F-Score@0.02 of each setting on the first --limit
buildings of --split (training buildings by default, fixed seed), beside the start it refines (the roof
network's field, or the hip rule with --roof hip), the hip-roof prior and the flat roof.
With --write-best OUT, writes a copy of the checkpoint whose configuration
samples with the setting of the best F-Score@0.001.
"""
import argparse
import itertools

from engine.data.dataset import PreparedDataset
from engine.diffusion.samplers import make_scheduler
from engine.nets.checkpoints import save_checkpoint
from engine.nets.config import ModelConfig
from engine.pipeline import ReconstructionPipeline
from engine.training.evaluate import evaluate_pipeline


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", default="data/roofgraph")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--split", default="train", choices=["train", "val"],
                        help="where to choose (train by default, so the validation split stays unseen)")
    parser.add_argument("--limit", type=int, default=16)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--start-t", type=int, nargs="+", default=[5, 10, 25, 50])
    parser.add_argument("--start-noise", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--write-best", help="checkpoint to write with the best setting as its default")
    parser.add_argument("--roof", choices=["network", "hip"], default="network",
                        help="the start's roof: the roof network's field (default) or the hip rule")
    parser.add_argument("--roofnet", help="roof-network checkpoint (default: the bundled one)")
    args = parser.parse_args()
    pipeline = ReconstructionPipeline.from_checkpoints(args.checkpoint, args.roofnet,
                                                       roof_network=args.roof == "network")
    model, config, extra = pipeline.model, pipeline.config, pipeline.checkpoint_extra
    dataset = PreparedDataset(args.data, split=args.split, limit=args.limit)
    print(f"{args.checkpoint} (step {extra.get('step')}), {len(dataset)} {args.split} buildings, "
          f"{args.points} points")
    print("start_t  noise  steps  F@0.001     CD e-3  F@0.02")
    report, best = None, None
    for start_t, noise in itertools.product(args.start_t, args.start_noise):
        pipeline.scheduler = make_scheduler(config, config.sampler, args.steps, start_t=start_t, start_noise=noise)
        report = evaluate_pipeline(pipeline, dataset, points=args.points, steps=args.steps, batch=8, progress=False,
                                   roof=args.roof)
        m = report["model"]
        print(f"{start_t:7d}  {noise:5.2f}  {report['settings']['steps']:5d}  {m['f_0.001']:7.3f}  "
              f"{m['cd'] * 1e3:9.3f}  {m['f_0.02']:6.3f}", flush=True)
        if best is None or m["f_0.001"] > best[0]:
            best = (m["f_0.001"], start_t, noise)
    for name in ("start", "hip", "flat_roof"):
        m = report[name]
        print(f"{name:>20}  {m['f_0.001']:7.3f}  {m['cd'] * 1e3:9.3f}  {m['f_0.02']:6.3f}")
    if args.write_best:
        best_config = ModelConfig.from_dict({**config.to_dict(), "start_t": best[1], "start_noise": best[2]})
        model.config = best_config
        save_checkpoint(args.write_best, model, best_config, {**extra, "sampling_sweep": {
            "start_t": best[1], "start_noise": best[2], "f_0.001": best[0], "split": args.split, "buildings": len(dataset)}})
        print(f"wrote {args.write_best}: start_t {best[1]}, start_noise {best[2]}")


if __name__ == "__main__":
    main()
