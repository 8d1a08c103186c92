"""The reverse process: DDPM ancestral and DDIM steps, plain and centred, and the scheduler of a configuration."""
from __future__ import annotations

import torch

from ..settings import SAMPLERS, SettingError
from .schedules import NoiseSchedule, centre


class Scheduler:
    """What DDPM and DDIM share: noising, and turning a model output into (x0, epsilon)."""

    def __init__(self, schedule: NoiseSchedule, centred: bool, prediction: str = "epsilon",
                 clip: float | None = None):
        self.schedule = schedule
        self.centred = centred
        self.prediction = prediction
        self.clip = clip  # sampling only: bound the implied x0 (clouds live in the unit sphere)
        self.timesteps: list[int] = []
        self.start_noise = 1.0  # the share of the forward noise added to a start cloud (first_sample)

    def noise_like(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        noise = torch.randn(x.shape, generator=generator, dtype=x.dtype, device="cpu").to(x.device)
        return centre(noise) if self.centred else noise

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """q(x_t | x0) for a batch of timesteps t (B,)."""
        ab = self.schedule.alpha_bar(t.cpu()).to(x0.device, x0.dtype)[:, None, None]
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def split(self, model_output: torch.Tensor, x_t: torch.Tensor, t: int):
        """The clean cloud and the noise that the model output implies at step t."""
        ab = float(self.schedule.alpha_bar(t))
        if self.prediction == "x0":
            x0 = centre(model_output) if self.centred else model_output
            eps = (x_t - ab ** 0.5 * x0) / (1 - ab) ** 0.5
        else:
            eps = centre(model_output) if self.centred else model_output
            x0 = (x_t - (1 - ab) ** 0.5 * eps) / ab ** 0.5
            if self.clip is not None:
                # Early in sampling a noise prediction implies an x0 far outside the unit sphere; clip it
                # (as DDPM codebases do) and take the noise that the clipped x0 implies.
                x0 = x0.clamp(-self.clip, self.clip)
                x0 = centre(x0) if self.centred else x0
                eps = (x_t - ab ** 0.5 * x0) / (1 - ab) ** 0.5
        return x0, eps

    def first_sample(self, shape, generator=None, start: torch.Tensor | None = None, dtype=torch.float32,
                     start_noise: float | None = None):
        """Where the reverse process begins: pure noise at T, or ``start`` noised to the first timestep.

        ``start_noise`` below 1 adds only that share of the forward noise to
        ``start``: at 0 the clean start cloud is taken for x_t, its own
        errors playing the part of the noise (SDEdit without the noise).
        """
        noise = self.noise_like(torch.empty(shape, dtype=dtype), generator)
        if start is None:
            return noise
        start_noise = self.start_noise if start_noise is None else start_noise
        t = torch.full((shape[0],), self.timesteps[0], dtype=torch.long)
        return self.add_noise(centre(start) if self.centred else start, start_noise * noise.to(start.device), t)

    def _finish(self, x: torch.Tensor) -> torch.Tensor:
        return centre(x) if self.centred else x



class DDPMScheduler(Scheduler):
    """Ancestral sampling over every timestep from ``start_t - 1`` down to 0."""

    def set_timesteps(self, steps: int | None = None, start_t: int | None = None):
        start_t = self.schedule.timesteps if start_t is None else start_t
        self.timesteps = list(range(start_t - 1, -1, -1))
        return self

    def step(self, model_output, index: int, x_t, generator=None):
        t = self.timesteps[index]
        x0, _ = self.split(model_output, x_t, t)
        beta = float(self.schedule.betas[t])
        ab = float(self.schedule.alpha_bar(t))
        ab_prev = float(self.schedule.alpha_bar(t - 1))
        mean = (beta * ab_prev ** 0.5 / (1 - ab)) * x0 + ((1 - ab_prev) * (1 - beta) ** 0.5 / (1 - ab)) * x_t
        if t > 0:
            variance = beta * (1 - ab_prev) / (1 - ab)
            mean = mean + variance ** 0.5 * self.noise_like(x_t, generator)
        return self._finish(mean)



class DDIMScheduler(Scheduler):
    """DDIM with any number of steps; ``eta=1`` over every timestep is ancestral DDPM."""

    def __init__(self, schedule, centred, prediction="epsilon", eta: float = 0.0, clip: float | None = None):
        super().__init__(schedule, centred, prediction, clip)
        self.eta = eta

    def set_timesteps(self, steps: int, start_t: int | None = None):
        start_t = self.schedule.timesteps if start_t is None else start_t
        steps = max(1, min(steps, start_t))
        spaced = torch.linspace(start_t - 1, 0, steps).round().long().tolist()
        self.timesteps = sorted(set(spaced), reverse=True)
        return self

    def step(self, model_output, index: int, x_t, generator=None):
        t = self.timesteps[index]
        t_prev = self.timesteps[index + 1] if index + 1 < len(self.timesteps) else -1
        x0, eps = self.split(model_output, x_t, t)
        ab = float(self.schedule.alpha_bar(t))
        ab_prev = float(self.schedule.alpha_bar(t_prev))
        sigma = self.eta * ((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev)) ** 0.5
        x_prev = ab_prev ** 0.5 * x0 + max(1 - ab_prev - sigma ** 2, 0.0) ** 0.5 * eps
        if sigma > 0:
            x_prev = x_prev + sigma * self.noise_like(x_t, generator)
        return self._finish(x_prev)


def make_scheduler(config, sampler: str, steps: int | None = None, eta: float = 0.0,
                   start_t: int | None = None, start_noise: float | None = None) -> Scheduler:
    """A scheduler for a model configuration, its timesteps set for sampling (from ``start_t``, default the
    config's) and its start noise (default the config's)."""
    scheduler = _timed_scheduler(config, sampler, steps, eta, start_t)
    scheduler.start_noise = config.start_noise if start_noise is None else start_noise
    return scheduler


def _timed_scheduler(config, sampler: str, steps: int | None, eta: float, start_t: int | None) -> Scheduler:
    schedule = NoiseSchedule(config.timesteps, config.beta_start, config.beta_end)
    if start_t is None:
        start_t = config.start_t if config.start == "prior" else config.timesteps
    if not 1 <= start_t <= config.timesteps:
        raise SettingError("start_t", f"(the start timestep) must lie in 1..{config.timesteps}, not {start_t}")
    clip = 1.0 if config.prediction == "epsilon" else None
    if steps is not None and not 1 <= steps <= start_t:
        raise SettingError("steps", f"{steps} cannot be honoured: this model's reverse process starts at timestep "
                           f"{start_t}, so it takes 1 to {start_t} steps, or 0 for its start alone (or give another "
                           f"start timestep)")
    if sampler == "ddpm" and steps is not None and steps != start_t:
        raise SettingError("steps", f"{steps} cannot be honoured with the ddpm sampler, which takes every timestep "
                           f"from {start_t}: give no steps, {start_t} steps, or use the ddim sampler")
    if sampler == "ddpm":
        return DDPMScheduler(schedule, config.centred, config.prediction, clip).set_timesteps(start_t=start_t)
    if sampler == "ddim":
        steps = config.sampler_steps if steps is None else steps
        return DDIMScheduler(schedule, config.centred, config.prediction, eta, clip).set_timesteps(steps, start_t)
    raise ValueError(f"unknown sampler {sampler!r}; use one of {SAMPLERS}")
