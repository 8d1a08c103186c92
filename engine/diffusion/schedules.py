"""The forward process: the noise schedule, and the centring of CCD-3DR's CDPM."""
from __future__ import annotations

import torch


def centre(x: torch.Tensor) -> torch.Tensor:
    """Subtract the mean over points (dim 1) of a batch of clouds (B, N, 3)."""
    return x - x.mean(dim=1, keepdim=True)



class NoiseSchedule:
    """Linear betas as in DDPM; cumulative products kept in float64 for accuracy."""

    def __init__(self, timesteps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02):
        self.timesteps = timesteps
        self.betas = torch.linspace(beta_start, beta_end, timesteps, dtype=torch.float64)
        self.alphas = 1.0 - self.betas
        self.alpha_bars = torch.cumprod(self.alphas, dim=0)

    def alpha_bar(self, t: torch.Tensor | int) -> torch.Tensor:
        """alpha_bar at t, with alpha_bar(-1) = 1 (the clean cloud)."""
        t = torch.as_tensor(t)
        padded = torch.cat([torch.ones(1, dtype=torch.float64), self.alpha_bars])
        return padded[t + 1]
