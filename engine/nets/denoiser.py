"""The conditional point-diffusion model: image encoder + projection conditioning + PVCNN.

Per-pixel conditioning (encoder features, mask, masked Sobel map, optionally
RGB) is computed once per image; at every reverse step it is projected onto
the partly denoised points through the camera (PC²'s projection conditioning)
and fed, with the points, to the PVCNN.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from ..diffusion.schedules import NoiseSchedule
from .pvcnn import ImageEncoder, PVCNN
from .projection import project_conditioning

SCALE_REFERENCE = 200.0  # source pixels; the typical radius of a RoofGraphDataset building
SIGMA_DATA = 0.35  # the spread of a coordinate of a unit-sphere building cloud


def condition_channel_count(config: ModelConfig) -> int:
    counts = {"features": config.feature_channels, "mask": 1, "sobel": 1, "rgb": 3, "prior_height": 1}
    return sum(counts[name] for name in config.conditioning) + 1  # + visibility


class PointDiffusionModel(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.encoder = ImageEncoder(config.feature_channels, config.condition_size) if "features" in config.conditioning else None
        self.network = PVCNN(condition_channel_count(config), config.width, config.voxel_resolution, config.blocks)
        schedule = NoiseSchedule(config.timesteps, config.beta_start, config.beta_end)
        self.register_buffer("alpha_bars", schedule.alpha_bars.float(), persistent=False)

    def preconditioning(self, t: torch.Tensor):
        """EDM's c_skip and c_out (Karras et al. 2022) for x0 prediction at timesteps t, shaped (B, 1, 1).

        With x~ = x_t / sqrt(alpha_bar) = x0 + sigma * noise, the network's
        output F gives x0 = c_skip * x~ + c_out * F: near t = 0 the model is
        the identity plus a small learned correction, so fine detail is
        learnt first instead of last.
        """
        ab = self.alpha_bars[t][:, None, None]
        sigma2 = (1 - ab) / ab
        c_skip = SIGMA_DATA ** 2 / (sigma2 + SIGMA_DATA ** 2)
        c_out = sigma2.sqrt() * SIGMA_DATA / (sigma2 + SIGMA_DATA ** 2).sqrt()
        return ab, c_skip, c_out

    def condition_maps(self, image: torch.Tensor, mask: torch.Tensor, sobel: torch.Tensor,
                       prior_height: torch.Tensor) -> torch.Tensor:
        """Per-pixel conditioning (B, C, S, S) from image (B, 3, 224, 224) in [0, 1], and (B, 1, 224, 224) maps:
        mask, Sobel and the prior's normalised roof height."""
        size = self.config.condition_size
        maps = []
        for name in self.config.conditioning:
            if name == "features":
                maps.append(self.encoder(image * 2 - 1))
            else:
                source = {"mask": mask, "sobel": sobel, "rgb": image, "prior_height": prior_height}[name]
                maps.append(F.interpolate(source, size=(size, size), mode="area"))
        return torch.cat(maps, dim=1)

    def forward(self, x_t, t, maps, camera, source_scale):
        """Model output (B, N, 3) for noisy points x_t (B, N, 3) at timesteps t (B,): x0 or the noise."""
        if self.config.prediction == "x0":
            ab, c_skip, c_out = self.preconditioning(t)
            x_in = x_t / ab.sqrt()  # undo the forward process's shrinking, so points project where they belong
        else:
            x_in = x_t
        condition = project_conditioning(x_in, camera, maps, self.config.camera,
                                         self.config.splat_radius, self.config.depth_tolerance)
        scale = torch.log(source_scale / SCALE_REFERENCE)[:, None].to(x_t.dtype)
        output = self.network(x_in, t, condition, scale)
        return c_skip * x_in + c_out * output if self.config.prediction == "x0" else output


def build_model(config: ModelConfig) -> PointDiffusionModel:
    return PointDiffusionModel(config)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def image_tensors(image: np.ndarray, *maps: np.ndarray, device="cpu"):
    """Batch-of-one tensors from a letterboxed uint8 image (S, S, 3) and per-pixel maps (S, S)."""
    image_t = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div(255.0)[None]
    return (image_t.to(device),) + tuple(torch.from_numpy(np.asarray(m, dtype=np.float32))[None, None].to(device)
                                         for m in maps)

