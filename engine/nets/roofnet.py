"""The roof network: a small U-Net from the letterboxed photo to the building's mask and roof field.

Input, at ``resolution`` pixels (the 224-pixel letterbox resampled): RGB, a
building mask and a channel that says whether that mask was given (1) or is
left for the network to find (0, the mask channel then zero). Training drops
the given mask half of the time, so one network serves both uses. Output, at
the letterbox's full size (bilinear from the network's resolution):

- ``mask``: logit of the building at the centre of the crop;
- ``downhill``: the roof's downhill direction per pixel (d column, d row),
  near zero where the roof is flat or on a ridge. It is a training target
  that teaches the faces (the shading shows which way they slope); the
  field the engine extrudes is the height;
- ``relative_height``: the roof's height between the eaves (0) and the ridge (1);
- ``presence`` (B,), with ``config.presence_head`` only: the logit that a building stands at the centre at all
  (PresenceHead), trained apart on the frozen network (engine.training.presence).

Plain torch, GroupNorm (batch statistics are poor at the small batches of a
CPU), nothing pretrained.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import RoofNetConfig

OUTPUT_CHANNELS = {"mask": 1, "downhill": 2, "relative_height": 1}
IMAGE_MEAN, IMAGE_STD = 0.45, 0.25
# The presence head: the bottleneck pooled over the square and over its central CENTRE_SHARE, and the mask's
# probability within CENTRE_RADIUS of the square's side around its centre (mean and most) and over all of it,
# through one hidden layer of PRESENCE_HIDDEN.
CENTRE_SHARE = 0.5
CENTRE_RADIUS = 0.12
MASK_STATISTICS = 3
PRESENCE_HIDDEN = 32


def conv_block(c_in: int, c_out: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.GroupNorm(min(groups, c_out), c_out), nn.SiLU(),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.GroupNorm(min(groups, c_out), c_out), nn.SiLU())


def presence_features(bottleneck: torch.Tensor, mask_logit: torch.Tensor) -> torch.Tensor:
    """(B, 2 C + MASK_STATISTICS) what the presence head reads: the bottleneck (B, C, h, w) pooled over the
    square and over its centre, and the mask's probability (B, 1, S, S) at the centre and over the square."""
    side = bottleneck.shape[-1]
    low, high = round(side * (1 - CENTRE_SHARE) / 2), round(side * (1 + CENTRE_SHARE) / 2)
    probability = torch.sigmoid(mask_logit[:, 0])
    size = probability.shape[-1]
    axis = torch.arange(size, device=probability.device) + 0.5 - size / 2
    disc = (axis[:, None] ** 2 + axis[None] ** 2) <= (CENTRE_RADIUS * size) ** 2
    centre = probability[:, disc]
    return torch.cat([bottleneck.mean(dim=(-2, -1)), bottleneck[..., low:high, low:high].mean(dim=(-2, -1)),
                      centre.mean(1, keepdim=True), centre.amax(1, keepdim=True),
                      probability.mean(dim=(-2, -1))[:, None]], dim=1)


class PresenceHead(nn.Module):
    """The logit that a building stands at the centre, from ``presence_features`` standardised by the training
    set's ``mean`` and ``std`` (buffers: they travel in the checkpoint)."""

    def __init__(self, channels: int):
        super().__init__()
        features = 2 * channels + MASK_STATISTICS
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("std", torch.ones(features))
        self.layers = nn.Sequential(nn.Linear(features, PRESENCE_HIDDEN), nn.SiLU(), nn.Linear(PRESENCE_HIDDEN, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.layers((features - self.mean) / self.std)[:, 0]


class RoofNet(nn.Module):
    def __init__(self, config: RoofNetConfig = RoofNetConfig()):
        super().__init__()
        self.config = config
        widths = config.widths
        self.down = nn.ModuleList()
        c_in = 5
        for width in widths:
            self.down.append(conv_block(c_in, width, config.groups))
            c_in = width
        self.up = nn.ModuleList(conv_block(widths[i + 1] + widths[i], widths[i], config.groups)
                                for i in reversed(range(len(widths) - 1)))
        self.head = nn.Conv2d(widths[0], sum(OUTPUT_CHANNELS.values()), 1)
        self.presence = PresenceHead(widths[-1]) if config.presence_head else None

    def forward(self, inputs: torch.Tensor) -> dict:
        """``inputs`` (B, 5, R, R) from :func:`network_inputs`; returns the outputs at ``output_size``."""
        skips = self.encode(inputs)
        outputs = self.decode(skips)
        if self.presence is not None:
            outputs["presence"] = self.presence(presence_features(skips[-1], outputs["mask"]))
        return outputs

    def encode(self, inputs: torch.Tensor) -> list[torch.Tensor]:
        """The down path's outputs, the bottleneck last."""
        skips = []
        x = inputs
        for index, block in enumerate(self.down):
            x = block(x if index == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        return skips

    def decode(self, skips: list[torch.Tensor]) -> dict:
        """The per-pixel outputs (OUTPUT_CHANNELS) at ``output_size`` from ``encode``'s."""
        x = skips[-1]
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = block(torch.cat([F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False), skip], 1))
        out = F.interpolate(self.head(x), size=(self.config.output_size,) * 2, mode="bilinear", align_corners=False)
        channels = torch.split(out, list(OUTPUT_CHANNELS.values()), dim=1)
        return dict(zip(OUTPUT_CHANNELS, channels))


def network_inputs(images: torch.Tensor, masks: torch.Tensor | None, resolution: int,
                   given: torch.Tensor | None = None) -> torch.Tensor:
    """Network input (B, 5, R, R) from letterboxed images (B, 3, S, S) in [0, 1] and masks (B, 1, S, S) or None.

    ``given`` (B,) marks which samples' masks the network is told (default: all when masks are passed).
    """
    size = (resolution, resolution)
    rgb = (F.interpolate(images, size=size, mode="area") - IMAGE_MEAN) / IMAGE_STD
    if masks is None:
        return torch.cat([rgb, torch.zeros_like(rgb[:, :2])], dim=1)
    flag = torch.ones(len(images)) if given is None else given.float()
    flag = flag.to(rgb)[:, None, None, None].expand_as(rgb[:, :1])
    mask = F.interpolate(masks.float(), size=size, mode="area") * flag
    return torch.cat([rgb, mask, flag], dim=1)


def image_batch(images: list[np.ndarray]) -> torch.Tensor:
    """Letterboxed uint8 RGB images (S, S, 3) as a float batch (B, 3, S, S) in [0, 1]."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
