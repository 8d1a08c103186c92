import torch

from engine.nets.config import get_config
from engine.diffusion.samplers import DDIMScheduler, DDPMScheduler, make_scheduler
from engine.diffusion.schedules import NoiseSchedule, centre


def toy_model(x, t):
    """A fixed, non-trivial function standing in for a network output (real torch, no mock)."""
    return torch.tanh(x * 1.3 + 0.1 * t.float()[:, None, None] / 1000.0) + 0.2


def run(scheduler, shape=(2, 64, 3), seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = scheduler.first_sample(shape, generator)
    means = []
    for index, t in enumerate(scheduler.timesteps):
        x = scheduler.step(toy_model(x, torch.full((shape[0],), t)), index, x, generator)
        means.append(x.mean(dim=1).abs().max().item())
    return x, means


def test_cdpm_stays_centred_at_every_reverse_step_and_ddpm_does_not():
    schedule = NoiseSchedule(timesteps=50)
    _, centred = run(DDPMScheduler(schedule, centred=True).set_timesteps())
    _, plain = run(DDPMScheduler(schedule, centred=False).set_timesteps())
    assert max(centred) < 1e-5
    assert max(plain) > 0.1


def test_cdpm_forward_noise_is_centred():
    scheduler = DDPMScheduler(NoiseSchedule(), centred=True)
    noise = scheduler.noise_like(torch.zeros(3, 500, 3), torch.Generator().manual_seed(1))
    assert noise.mean(dim=1).abs().max() < 1e-6


def test_ddim_with_eta_one_over_every_step_is_ancestral_ddpm():
    schedule = NoiseSchedule(timesteps=60)
    for centred in (False, True):
        for prediction in ("epsilon", "x0"):
            ddpm, _ = run(DDPMScheduler(schedule, centred, prediction).set_timesteps())
            ddim, _ = run(DDIMScheduler(schedule, centred, prediction, eta=1.0).set_timesteps(60))
            torch.testing.assert_close(ddim, ddpm, rtol=1e-4, atol=1e-4)


def test_clipped_sampling_stays_in_the_unit_cube_and_still_matches_ddpm():
    schedule = NoiseSchedule(timesteps=60)
    ddpm, _ = run(DDPMScheduler(schedule, True, "epsilon", clip=1.0).set_timesteps())
    ddim, _ = run(DDIMScheduler(schedule, True, "epsilon", eta=1.0, clip=1.0).set_timesteps(60))
    torch.testing.assert_close(ddim, ddpm, rtol=1e-4, atol=1e-4)
    scheduler = DDPMScheduler(NoiseSchedule(), True, "epsilon", clip=1.0)
    x_t = torch.randn(1, 50, 3)
    x0, _ = scheduler.split(torch.randn(1, 50, 3) * 5, x_t, 999)
    assert x0.abs().max() <= 2.0  # clipped to the unit cube, then re-centred
    unclipped, _ = DDPMScheduler(NoiseSchedule(), True, "epsilon").split(torch.randn(1, 50, 3) * 5, x_t, 999)
    assert unclipped.abs().max() > 10


def test_ddim_eta_zero_is_deterministic_and_differs_from_ancestral():
    schedule = NoiseSchedule(timesteps=60)
    a, _ = run(DDIMScheduler(schedule, True).set_timesteps(10), seed=3)
    b, _ = run(DDIMScheduler(schedule, True).set_timesteps(10), seed=3)
    ancestral, _ = run(DDPMScheduler(schedule, True).set_timesteps(), seed=3)
    torch.testing.assert_close(a, b)
    assert (a - ancestral).abs().max() > 1e-3


def test_split_recovers_x0_and_noise_for_both_parameterisations():
    schedule = NoiseSchedule()
    x0 = centre(torch.randn(1, 100, 3))
    noise = centre(torch.randn(1, 100, 3))
    t = torch.tensor([400])
    for prediction, output in (("x0", x0), ("epsilon", noise)):
        scheduler = DDPMScheduler(schedule, True, prediction)
        x_t = scheduler.add_noise(x0, noise, t)
        got_x0, got_noise = scheduler.split(output, x_t, 400)
        torch.testing.assert_close(got_x0, x0, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(got_noise, noise, rtol=1e-4, atol=1e-5)


def test_prior_start_begins_at_start_t():
    config = get_config("aim2pc")
    scheduler = make_scheduler(config, "ddim", 10)
    assert scheduler.timesteps[0] == config.start_t - 1 and scheduler.timesteps[-1] == 0
    assert len(make_scheduler(config, "ddpm").timesteps) == config.start_t
