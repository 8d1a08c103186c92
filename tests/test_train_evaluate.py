import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import REPO, TINY, train_then_sigterm
from engine.nets.config import get_config
from engine.data.dataset import PreparedDataset
from engine.diffusion.samplers import Scheduler
from engine.diffusion.schedules import NoiseSchedule
from engine.errors import EngineError
from engine.pipeline import ReconstructionPipeline
from engine.training.evaluate import evaluate_pipeline
from engine.nets.denoiser import build_model
from engine.training.loop import STATE_FILE
from engine.training.refinement import TrainingSet, chamfer_loss, diffusion_loss, dihedral, train_refinement
from engine.training.settings import RefinementTraining, objective_overrides


def tiny_training(data, config="aim2pc", **settings) -> RefinementTraining:
    return RefinementTraining(data=data, model=get_config(config, **TINY), batch_size=2, warmup=2,
                              validate_buildings=0, **settings)


def test_resumed_run_matches_an_uninterrupted_one(synthetic_prepared, tmp_path):
    straight = train_refinement(tmp_path / "straight", tiny_training(synthetic_prepared, steps=4), checkpoint_minutes=60)
    train_refinement(tmp_path / "resumed", tiny_training(synthetic_prepared, steps=4), checkpoint_minutes=60,
                     stop_after=2)
    # A resume takes the run's own settings; those it names must be the run's.
    with pytest.raises(EngineError, match=r"^--resume: .*resumed was trained with --steps 4, not 5; --batch 2, not 3: "
                                          r"give its --steps and --batch to continue it"):
        train_refinement(tmp_path / "resumed", {"steps": 5, "batch_size": 3, "seed": 0}, resume=True)
    resumed = train_refinement(tmp_path / "resumed", tiny_training(synthetic_prepared, steps=4), resume=True,
                               checkpoint_minutes=60)
    assert resumed["step"] == straight["step"] == 4
    assert resumed["loss"] == straight["loss"]
    a = torch.load(tmp_path / "straight" / STATE_FILE, weights_only=True)
    b = torch.load(tmp_path / "resumed" / STATE_FILE, weights_only=True)
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    with pytest.raises(EngineError, match="already holds a run"):
        train_refinement(tmp_path / "straight", tiny_training(synthetic_prepared, steps=4))


@pytest.mark.slow
def test_a_training_stopped_by_a_signal_says_so_and_resumes(synthetic_prepared, tmp_path):
    # As train-roof: scripts take "model written" to mean finished, so a stopped run says how to resume instead.
    ended = train_then_sigterm(["train", "--data", synthetic_prepared, "--out", tmp_path / "run", "--config", "ccd3dr",
                                "--steps", "100000", "--batch", "2", "--validate-buildings", "0",
                                "--checkpoint-minutes", "0.001"], tmp_path / "run" / STATE_FILE)
    assert ended.returncode == 130, ended.stderr
    assert "model written" not in ended.stdout
    assert "give the same command with --resume to continue it" in ended.stderr
    stopped = torch.load(tmp_path / "run" / STATE_FILE, weights_only=True)["step"]
    assert 0 < stopped < 100000
    resumed = train_refinement(tmp_path / "run", resume=True, stop_after=stopped + 1)
    assert resumed["step"] == stopped + 1


def test_dihedral_augmentation_keeps_the_cloud_on_its_image(synthetic_prepared):
    from engine.nets.projection import project

    def on_mask(row):
        uv, _ = project(row["target"][None].double(), row["camera"][None].double(), "orthographic")
        col, line = uv[0, :, 0].long().clamp(0, 223), uv[0, :, 1].long().clamp(0, 223)
        return row["mask"][0][line, col].float().mean().item()

    item = TrainingSet(PreparedDataset(synthetic_prepared, split="train"), 2000).building(0)
    untouched = on_mask(item)  # wall points on the outline fall just outside half the time
    assert untouched > 0.85
    for seed in range(8):
        assert on_mask(dihedral(item, torch.Generator().manual_seed(seed))) == pytest.approx(untouched, abs=0.01)
    turned = dict(item, target=item["target"][:, [1, 0, 2]])  # the cloud alone transposed: off its oblong mask
    assert on_mask(turned) < untouched - 0.1


def tiny_model_for_one_building(prepared, overrides: dict):
    torch.manual_seed(0)
    config = get_config("aim2pc", **{**TINY, "width": 16, "voxel_resolution": 8, "train_points": 512, **overrides})
    return build_model(config), PreparedDataset(prepared, split="train", limit=1)


def fit_one_building(model, dataset, steps: int, augment: bool) -> None:
    """Train ``model`` on batches of the dataset's one building, with its configuration's objective."""
    config = model.config
    data = TrainingSet(dataset, config.train_points, objective=config.objective)
    scheduler = Scheduler(NoiseSchedule(), config.centred, config.prediction)
    optimiser = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for step in range(steps):
        generator = torch.Generator().manual_seed(step)
        loss = diffusion_loss(model, scheduler, data.batch([0, 0], generator, augment=augment), generator, "cpu")
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


@pytest.mark.slow
def test_a_tiny_model_overfits_one_building(synthetic_prepared):
    """Trained on one house, the denoiser turns that house's noised prior into a cloud much nearer the truth."""
    model, dataset = tiny_model_for_one_building(synthetic_prepared, {"start_noise": 1.0})

    def chamfer_of_a_sample():
        report = evaluate_pipeline(ReconstructionPipeline(model.eval()), dataset, points=1000, steps=8, batch=1,
                                   progress=False, roof="hip")
        model.train()
        return report["model"]["cd"]

    before = chamfer_of_a_sample()
    fit_one_building(model, dataset, steps=120, augment=False)
    after = chamfer_of_a_sample()
    assert after < 0.5 * before, (before, after)


def test_evaluation_on_two_buildings_writes_the_documented_json(synthetic_prepared, tiny_checkpoint, tmp_path):
    out = tmp_path / "metrics.json"
    done = subprocess.run([sys.executable, "-m", "engine", "evaluate", "--data", str(synthetic_prepared),
                           "--checkpoint", str(tiny_checkpoint), "--split", "train", "--limit", "2",
                           "--points", "1000", "--steps", "2", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    assert report["buildings"] == 2 and len(report["per_building"]) == 2
    for row in ("model", "start", "hip", "flat_roof", "oracle_field"):
        assert set(report[row]) == {"cd", "f_0.001", "f_0.02"}
    assert report["settings"]["points"] == 1000 and report["settings"]["steps"] == 2
    assert {"name", "model", "flat_roof"} <= set(report["per_building"][0])
    # The start (the roof network's field) and the hip-roof prior of a hip or gable house beat the flat
    # roof, and the true field bounds them; scores are in their ranges.
    assert report["start"]["f_0.001"] > report["flat_roof"]["f_0.001"]
    assert report["hip"]["f_0.001"] > report["flat_roof"]["f_0.001"]
    assert report["oracle_field"]["f_0.001"] >= report["hip"]["f_0.001"]
    assert 0 <= report["model"]["f_0.001"] <= 1 and report["model"]["cd"] > 0


@pytest.mark.slow
def test_two_process_training_with_torchrun(synthetic_prepared, tmp_path):
    out = tmp_path / "ddp"
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                           "--master_port", "29533", "-m", "engine", "train", "--data", str(synthetic_prepared),
                           "--out", str(out), "--steps", "2", "--batch", "4", "--validate-buildings", "0",
                           "--config", "ccd3dr"],
                          cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    state = torch.load(out / STATE_FILE, weights_only=True)
    assert state["step"] == 2


def worker_of_rank(torchrun_pid: int, rank: int) -> int:
    """The pid of torchrun's worker process with this RANK (Linux: /proc)."""
    for child in Path(f"/proc/{torchrun_pid}/task/{torchrun_pid}/children").read_text().split():
        environment = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        if f"RANK={rank}".encode() in environment:
            return int(child)
    raise AssertionError(f"no worker of rank {rank} under torchrun {torchrun_pid}")


@pytest.mark.slow
def test_a_signal_to_one_torchrun_worker_stops_every_worker_at_the_same_step(synthetic_prepared, tmp_path):
    """A signal that reaches one worker only (or the workers at different steps) must not leave the others
    waiting in their next all-reduce: all stop after the same step, the first saves it and says so."""
    out = tmp_path / "ddp"
    ended = train_then_sigterm(["train", "--data", synthetic_prepared, "--out", out, "--steps", "100000", "--batch", "4",
                                "--validate-buildings", "0", "--config", "ccd3dr", "--checkpoint-minutes", "0"],
                               out / STATE_FILE, launcher=("-m", "torch.distributed.run", "--nproc_per_node", "2",
                                                           "--master_port", "29534"),
                               signalled=lambda process: worker_of_rank(process.pid, 1),
                               env={**os.environ, "OMP_NUM_THREADS": "1"})
    # torchrun itself reports the first worker's exit status 130 as a failure; that worker did not fail.
    state = torch.load(out / STATE_FILE, weights_only=True)
    assert 0 < state["step"] < 100000 and f"stopped at step {state['step']} of 100000" in ended.stderr, \
        ended.stderr[-3000:]


def test_prior_projection_pairs_each_prior_point_with_its_nearest_true_point(synthetic_prepared):
    from scipy.spatial import cKDTree

    data = TrainingSet(PreparedDataset(synthetic_prepared, split="train"), 300, objective="prior_projection")
    for augment in (False, True):
        batch = data.batch([0, 1], torch.Generator().manual_seed(4), augment=augment)
        assert batch["source"].shape == batch["target"].shape == (2, 300, 3)
        for b in range(2):
            source, target = batch["source"][b].numpy(), batch["target"][b].numpy()
            if not augment:  # every target is the truth's point nearest its source
                truth = data.building(b)["target"].numpy()
                _, nearest = cKDTree(truth).query(source)
                assert (truth[nearest] == target).all()
            # Augmented or not, pairs stay pairs: a prior point and the true point beside it.
            gap = ((source - target) ** 2).sum(-1) ** 0.5
            assert np.median(gap) < 0.05 and gap.max() < 0.6
    loss = diffusion_loss(build_model(get_config("aim2pc", objective="prior_projection", **TINY)),
                          Scheduler(NoiseSchedule(), True, "x0"), batch, torch.Generator().manual_seed(0), "cpu")
    assert torch.isfinite(loss)


def test_the_chamfer_objective_teaches_the_one_step_that_is_sampled(synthetic_prepared):
    """Trained on one house, the deterministic step from its (hip) start ends nearer the truth than the start."""
    model, dataset = tiny_model_for_one_building(synthetic_prepared, objective_overrides("chamfer"))
    assert (model.config.start_t, model.config.sampler_steps, model.config.start_noise) == (1, 1, 0.0)
    fit_one_building(model, dataset, steps=60, augment=True)
    report = evaluate_pipeline(ReconstructionPipeline(model.eval()), dataset, points=2000, batch=1, progress=False,
                               roof="hip")
    assert report["model"]["cd"] < 0.8 * report["start"]["cd"], report


def test_chamfer_loss_is_zero_on_the_truth_and_counts_both_ways():
    truth = torch.rand(1, 40, 3)
    assert chamfer_loss(truth, truth).item() == 0.0
    # All points on one true point: every one is exact, but the truth's other points are not covered.
    collapsed = truth[:, :1].expand(-1, 40, -1)
    expected = (truth - truth[:, :1]).pow(2).sum(-1).mean()
    assert torch.isclose(chamfer_loss(collapsed, truth), expected)
