"""The batch's stages on a real drawn block: a building whose heights cannot be read fails alone, the others
are written; the plan holds no pixels; the workers share one orthophoto file and leave none behind."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.batch.buildings import BlockContext, Job, run_job
from engine.batch.cues import BlockCues
from engine.batch.plan import BuildingPlan, plan_building
from engine.batch.runner import build_worker
from engine.geo.footprints import read_footprints
from engine.geo.orthophoto import read_orthophoto
from engine.heights.shadows import Sun

sys.path.insert(0, str(REPO / "examples"))
from make_block import make_block  # noqa: E402


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return make_block(tmp_path_factory.mktemp("block"), count=3)


def test_a_building_whose_height_reading_raises_is_recorded_as_failed_and_the_block_goes_on(block, tmp_path):
    photo = read_orthophoto(block["tif"])
    settings = Settings(points=300, eave_height=4.0)
    cues = BlockCues(Sun(200.0, 40.0))
    plans = [plan_building(footprint, index, photo, settings, cues)
             for index, footprint in enumerate(read_footprints(block["geojson"], photo.crs))]
    assert all(isinstance(plan, BuildingPlan) for plan in plans)
    assert not any(isinstance(value, np.ndarray) for plan in plans for value in vars(plan).values())  # no pixels
    # The footprint changed under the plan: walls from 50 m cannot end at the user's 4 m eave, which the rule
    # refuses, now in the worker, for this building alone.
    plans[1].attributes = {"min_height": "50"}
    context = BlockContext(settings, cues, str(tmp_path), photo.transform, photo.crs, (0.0, 0.0))
    (tmp_path / "buildings").mkdir()
    entries = run_job(build_worker(settings, "cpu", photo),
                      Job(plans, [plan.id for plan in plans], {"seed": 0, "ids": [p.id for p in plans]}, context))
    statuses = {entry["id"]: entry["status"] for entry in entries}
    assert statuses == {plans[0].id: "done", plans[1].id: "failed", plans[2].id: "done"}
    failed = next(entry for entry in entries if entry["status"] == "failed")
    assert failed["reason"].startswith("height reading failed:") and "50" in failed["reason"]
    assert json.loads((tmp_path / f"buildings/{plans[1].id}.json").read_text())["status"] == "failed"
    assert (tmp_path / f"buildings/{plans[0].id}.ply").exists()


@pytest.mark.slow
def test_two_workers_map_one_orthophoto_file_and_remove_it(block, tmp_path):
    import tempfile

    before = set(Path(tempfile.gettempdir()).glob("aim2pc-orthophoto-*"))
    manifest = run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=Settings(points=300, batch_size=1),
                         workers=2)
    assert manifest["done"] == 3
    assert set(Path(tempfile.gettempdir()).glob("aim2pc-orthophoto-*")) == before


@pytest.mark.slow
def test_workers_that_cannot_load_their_models_end_the_run_with_why_not_a_hang(block, tmp_path):
    """A checkpoint whose header reads but whose weights do not fit its network fails in the workers' start: the
    run ends with that one line (a pool restarts an initializer that raises, forever)."""
    import torch

    from engine.errors import EngineError
    from engine.nets.checkpoints import shipped

    data = torch.load(shipped("refinement"), weights_only=True)
    name = next(iter(data["model"]))
    data["model"][name] = torch.zeros(3)  # a tensor of another shape
    broken = tmp_path / "broken.pt"
    torch.save(data, broken)
    with pytest.raises(EngineError, match="broken.pt"):
        run_batch(block["tif"], block["geojson"], tmp_path / "out", workers=2,
                  settings=Settings(points=300, batch_size=1, checkpoint=str(broken)))
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_a_seed_that_would_overflow_for_a_later_batch_is_refused_before_any_work(block, tmp_path):
    """Batch k draws its noise with seed + k: a seed whose last batch would pass 2**32 - 1 is one line naming the
    largest that fits, not three buildings failing late."""
    from engine.errors import EngineError

    with pytest.raises(EngineError, match=r"--seed 4294967295 is too large .* give --seed 4294967293 or less"):
        run_batch(block["tif"], block["geojson"], tmp_path / "out", workers=1,
                  settings=Settings(points=300, batch_size=1, seed=4294967295))
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
