"""Parameter count and the time of one network evaluation, and of one training step, on this machine.

    python -m bench.speed.network_speed [--config aim2pc] [--points 10000] [--batch 8]
"""
import argparse
import time

import torch

from engine.nets.config import get_config
from engine.nets.denoiser import build_model, parameter_count


def timed(function, repeats):
    function()
    start = time.perf_counter()
    for _ in range(repeats):
        function()
    return (time.perf_counter() - start) / repeats


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", default="aim2pc")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--train-points", type=int, default=None)
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--resolution", type=int, default=None)
    args = parser.parse_args()
    overrides = {k: v for k, v in (("width", args.width), ("voxel_resolution", args.resolution)) if v}
    config = get_config(args.config, **overrides)
    model = build_model(config)
    print(f"config {config.name}: width {config.width}, voxel resolution {config.voxel_resolution}, "
          f"blocks {config.blocks}, parameters {parameter_count(model):,}, threads {torch.get_num_threads()}")

    def batch(size, points):
        image = torch.rand(size, 3, 224, 224)
        mask = (torch.rand(size, 1, 224, 224) > 0.5).float()
        x = torch.randn(size, points, 3) * 0.5
        camera = torch.tensor([[0.0, 0.0, 2.5]]).repeat(size, 1)
        return image, mask, x, camera, torch.full((size,), 200.0), torch.randint(0, 100, (size,))

    image, mask, x, camera, scale, t = batch(1, args.points)
    with torch.no_grad():
        maps = model.condition_maps(image, mask, mask, mask)
        seconds = timed(lambda: model(x, t, maps, camera, scale), 5)
    print(f"inference: one network evaluation at {args.points} points: {seconds * 1000:.0f} ms")

    points = args.train_points or config.train_points
    image, mask, x, camera, scale, t = batch(args.batch, points)
    optimiser = torch.optim.AdamW(model.parameters(), 1e-3)

    def step():
        loss = (model(x, t, model.condition_maps(image, mask, mask, mask), camera, scale) - x).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    print(f"training: one step at batch {args.batch}, {points} points: {timed(step, 3):.2f} s")


if __name__ == "__main__":
    main()
