"""A point-voxel CNN (PVCNN / PVD style) in plain torch, and the small image encoder.

Each point-voxel block scatters point features into a voxel grid (mean per
voxel), runs two 3-D convolutions there, reads the grid back at every point
by trilinear interpolation and adds a shared-MLP point branch and the
timestep embedding. No custom CUDA or C++: scatter is ``index_add_`` and
trilinear devoxelisation is ``grid_sample``.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def voxelise(features: torch.Tensor, coords: torch.Tensor, resolution: int) -> torch.Tensor:
    """Mean of point features (B, N, C) per voxel of a grid over [-1, 1]^3; returns (B, C, R, R, R).

    Voxel i along an axis covers [-1 + 2i/R, -1 + 2(i+1)/R); points outside are clamped to the border.
    """
    batch, count, channels = features.shape
    cell = ((coords + 1) * 0.5 * resolution).floor().long().clamp(0, resolution - 1)
    index = (cell[..., 2] * resolution + cell[..., 1]) * resolution + cell[..., 0]  # z, y, x order
    index = index + (torch.arange(batch, device=coords.device) * resolution ** 3)[:, None]
    flat_index = index.reshape(-1)
    sums = features.new_zeros(batch * resolution ** 3, channels).index_add_(0, flat_index, features.reshape(-1, channels))
    counts = features.new_zeros(batch * resolution ** 3).index_add_(0, flat_index, features.new_ones(batch * count))
    grid = sums / counts.clamp_min(1)[:, None]
    return grid.reshape(batch, resolution, resolution, resolution, channels).permute(0, 4, 1, 2, 3)


def devoxelise(grid: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Trilinear read of a grid (B, C, R, R, R) at points (B, N, 3) in [-1, 1]; returns (B, N, C)."""
    sample = coords.clamp(-1, 1)[:, :, None, None, :]  # grid_sample reads x, y, z from the last axis
    values = F.grid_sample(grid, sample, mode="bilinear", padding_mode="border", align_corners=False)
    return values[:, :, :, 0, 0].transpose(1, 2)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """The standard sinusoidal embedding (Transformer / DDPM) of integer timesteps."""
    half = dim // 2
    frequencies = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    angles = t.float()[:, None] * frequencies[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class PointVoxelBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, resolution: int, embedding: int):
        super().__init__()
        self.resolution = resolution
        groups = max(1, out_channels // 8)
        self.voxel = nn.Sequential(
            nn.Conv3d(in_channels, out_channels, 3, padding=1), nn.GroupNorm(groups, out_channels), nn.SiLU(),
            nn.Conv3d(out_channels, out_channels, 3, padding=1), nn.GroupNorm(groups, out_channels), nn.SiLU(),
        )
        self.point = nn.Sequential(nn.Linear(in_channels, out_channels), nn.SiLU(), nn.Linear(out_channels, out_channels))
        self.time = nn.Linear(embedding, out_channels)
        self.norm = nn.LayerNorm(out_channels)

    def forward(self, features, coords, embedding):
        voxel = devoxelise(self.voxel(voxelise(features, coords, self.resolution)), coords)
        return F.silu(self.norm(voxel + self.point(features) + self.time(embedding)[:, None, :]))


class PVCNN(nn.Module):
    """Noisy points plus per-point conditioning in, one 3-vector per point out."""

    def __init__(self, condition_channels: int, width: int = 32, resolution: int = 16, blocks: int = 3,
                 global_channels: int = 1):
        super().__init__()
        self.embedding_dim = width * 4
        self.time_mlp = nn.Sequential(nn.Linear(width, self.embedding_dim), nn.SiLU(),
                                      nn.Linear(self.embedding_dim, self.embedding_dim))
        self.global_mlp = nn.Linear(global_channels, self.embedding_dim)
        channels = [3 + condition_channels] + [width] * blocks
        self.blocks = nn.ModuleList(PointVoxelBlock(channels[i], channels[i + 1], resolution, self.embedding_dim)
                                    for i in range(blocks))
        # The max-pooled shape code tells every point what the whole building looks like (roof type, proportions).
        self.head = nn.Sequential(nn.Linear(width * blocks + width, width * 2), nn.SiLU(), nn.Linear(width * 2, 3))
        self.shape_code = nn.Linear(width * blocks, width)
        self.width = width
        # Start as "no correction": an untrained model returns its input (x0 mode) or zero noise.
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, points, t, condition, global_condition):
        embedding = self.time_mlp(timestep_embedding(t, self.width)) + self.global_mlp(global_condition)
        features = torch.cat([points, condition], dim=-1)
        outputs = []
        for block in self.blocks:
            features = block(features, points, embedding)
            outputs.append(features)
        stacked = torch.cat(outputs, dim=-1)
        code = self.shape_code(stacked.max(dim=1).values)
        return self.head(torch.cat([stacked, code[:, None, :].expand(-1, stacked.shape[1], -1)], dim=-1))


class ImageEncoder(nn.Module):
    """A small CNN trained with the model (no pretrained weights can be downloaded here).

    RGB (B, 3, 224, 224) in, features (B, C, S, S) out; computed once per image,
    not at every diffusion step.
    """

    def __init__(self, out_channels: int = 16, size: int = 112, hidden: int = 32):
        super().__init__()
        self.size = size
        self.layers = nn.Sequential(
            nn.Conv2d(3, hidden // 2, 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(hidden // 2, hidden, 3, stride=2, padding=1), nn.GroupNorm(4, hidden), nn.SiLU(),
            nn.Conv2d(hidden, hidden, 3, padding=2, dilation=2), nn.GroupNorm(4, hidden), nn.SiLU(),
            nn.Conv2d(hidden, hidden, 3, padding=4, dilation=4), nn.GroupNorm(4, hidden), nn.SiLU(),
            nn.Conv2d(hidden, out_channels, 1),
        )

    def forward(self, image):
        return F.interpolate(self.layers(image), size=(self.size, self.size), mode="bilinear", align_corners=False)

    def load_local_weights(self, path) -> None:
        """Start from a user's own encoder weights (a state dict file; nothing is downloaded)."""
        from ..errors import EngineError

        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            self.load_state_dict(state.get("encoder", state) if isinstance(state, dict) else state)
        except FileNotFoundError:
            raise EngineError(f"encoder weights not found: {path}") from None
        except Exception as error:
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise EngineError(f"encoder weights {path} do not fit this encoder ({first}): "
                              f"give a state dict saved from engine.nets.pvcnn.ImageEncoder") from None
