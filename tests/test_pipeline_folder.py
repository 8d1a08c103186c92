"""The pipeline saved and loaded whole (engine.pipeline.ReconstructionPipeline.from_pretrained / save_pretrained):
the shipped folder engine/models/aim2pc/ and its index, a folder saved and loaded again giving the same
reconstruction, and a changed, missing or malformed file refused in one line that names it and the fix."""
import json
import shutil

import numpy as np
import pytest
import torch

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO, run_engine_cli
from engine.core.files import read_ply
from engine.errors import EngineError
from engine.heights.correction import HeightCorrection
from engine.nets import checkpoints
from engine.nets.checkpoints import COMPONENTS, INDEX, SHIPPED, read_index, record_file
from engine.pipeline import ReconstructionPipeline, reconstruct

SUN = {"elevation_deg": 35.0, "elevation_from": "given", "azimuth_deg": None, "azimuth_from": None}
# A generated house whose shadow the reader takes (tests/data/shadow_block; the bundled example's shadow says
# walls of 1 m, which the reader refuses as implausible for its footprint).
SHADOW_HOUSE = REPO / "tests" / "data" / "shadow_block" / "syn44_000000"
SHADOW_GSD = json.loads((SHADOW_HOUSE.parent / "truth.json").read_text())[SHADOW_HOUSE.name]["gsd_m"]
FOLDER = REPO / "engine" / "models" / "aim2pc"


@pytest.fixture(scope="module")
def shipped():
    return ReconstructionPipeline.from_pretrained()


def copied(tmp_path):
    """A copy of the shipped folder to spoil."""
    return shutil.copytree(SHIPPED, tmp_path / "pipeline")


def heights_reading(pipeline):
    """A generated house at true size with a sun elevation: every component works (the roof network's field and
    shading, the refinement's step, the scheduler's settings, the height correction)."""
    return reconstruct(f"{SHADOW_HOUSE}.jpg", mask=f"{SHADOW_HOUSE}_mask.png", pipeline=pipeline, points=1000,
                       gsd=SHADOW_GSD, sun=SUN, height_correction="learned")


def test_the_shipped_pipeline_is_one_folder_whose_index_names_every_component(shipped):
    assert SHIPPED == FOLDER
    index = json.loads((FOLDER / INDEX).read_text())
    assert index["format"] == "aim2pc-pipeline" and list(index["components"]) == list(COMPONENTS)
    for name, entry in index["components"].items():
        assert (FOLDER / entry["file"]).is_file() and (FOLDER / entry["card"]).read_text().startswith("# "), name
    assert read_index().verified("roofnet") == FOLDER / "roofnet_default.pt"
    # The engine's default paths are the folder's, as its index names them: no second list of files.
    assert checkpoints.DEFAULT_CHECKPOINT == FOLDER / index["components"]["refinement"]["file"]
    assert checkpoints.DEFAULT_ROOFNET == FOLDER / index["components"]["roofnet"]["file"]
    from engine.heights import correction

    assert correction.DEFAULT_CHECKPOINT == FOLDER / index["components"]["height_correction"]["file"]
    # Every component is in the pipeline; the scheduler settings are what the refinement's configuration takes.
    assert shipped.roofnet is not None and isinstance(shipped.height_correction, HeightCorrection)
    assert (shipped.scheduler_settings.sampler, shipped.scheduler_settings.steps) == \
        (shipped.config.sampler, shipped.config.sampler_steps) == ("ddim", 1)
    assert sorted(shipped.cards) == sorted(COMPONENTS)


def test_from_checkpoints_is_from_pretrained_of_the_shipped_folder(shipped):
    again = ReconstructionPipeline.from_checkpoints()
    for a, b in ((shipped.model, again.model), (shipped.roofnet, again.roofnet)):
        for (key, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(x, y), key
    assert again.scheduler_settings == shipped.scheduler_settings
    assert np.array_equal(again.height_correction.mean, shipped.height_correction.mean)
    assert ReconstructionPipeline.from_checkpoints(roof_network=False).roofnet is None


def test_save_then_load_gives_the_same_reconstruction(shipped, tmp_path):
    saved = shipped.save_pretrained(tmp_path / "saved")
    index = read_index(saved)
    assert sorted(p.name for p in saved.iterdir()) == sorted(
        [INDEX] + [index.entries[n][key] for n in COMPONENTS for key in ("file", "card")])
    assert [p.name for p in tmp_path.iterdir()] == ["saved"]  # no temporary folder left beside it
    assert index.card_text("refinement") == (FOLDER / "refinement.md").read_text()
    loaded = ReconstructionPipeline.from_pretrained(saved)
    assert loaded.roofnet_extra == shipped.roofnet_extra and loaded.checkpoint_extra == shipped.checkpoint_extra
    assert loaded.height_correction.trained_on == shipped.height_correction.trained_on
    first, second = heights_reading(shipped), heights_reading(loaded)
    np.testing.assert_array_equal(first.points, second.points)
    assert first.settings == second.settings
    assert first.settings["height_source"] == "image" and "correction" in first.settings["height_cues"]
    # Saved again over itself: replaced, and it loads.
    loaded.save_pretrained(saved)
    assert ReconstructionPipeline.from_pretrained(saved).scheduler_settings == shipped.scheduler_settings


def test_the_scheduler_settings_are_a_component(shipped, tmp_path):
    folder = copied(tmp_path)
    (folder / "scheduler.json").write_text(json.dumps({"format": "aim2pc-scheduler", "sampler": "ddim", "steps": 0}))
    with pytest.raises(EngineError, match="scheduler.json.*does not match the sha256"):
        ReconstructionPipeline.from_pretrained(folder)
    assert record_file(folder / "scheduler.json") == "scheduler"  # as a deliberate replacement records it
    start_only = ReconstructionPipeline.from_pretrained(folder)
    rgb = np.asarray(__import__("cv2").imread(str(EXAMPLE_IMAGE))[..., ::-1])
    mask = __import__("cv2").imread(str(EXAMPLE_MASK), 0) > 127
    assert start_only([rgb], [mask], points=500, roof="hip").steps == 0
    assert shipped([rgb], [mask], points=500, roof="hip").steps == 1
    assert start_only([rgb], [mask], points=500, roof="hip", steps=1).steps == 1


@pytest.mark.parametrize("name", list(COMPONENTS))
def test_a_changed_component_is_refused_naming_the_file_and_the_fix(tmp_path, name):
    folder = copied(tmp_path)
    path = read_index(folder).file(name)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit
    path.write_bytes(bytes(data))
    with pytest.raises(EngineError) as raised:
        ReconstructionPipeline.from_pretrained(folder)
    message = str(raised.value)
    assert "\n" not in message and str(path) in message and "sha256" in message and str(folder / INDEX) in message
    assert "save_pretrained" in message


def test_the_shipped_folder_names_its_own_fix(monkeypatch, tmp_path):
    folder = copied(tmp_path)
    monkeypatch.setattr(checkpoints, "SHIPPED", folder.resolve())
    (folder / "height_correction.pt").write_bytes(b"not it")
    with pytest.raises(EngineError, match="git checkout -- engine/models/pipeline.*reinstall the extension"):
        HeightCorrection()


def test_a_missing_file_or_a_malformed_index_is_refused(tmp_path):
    folder = copied(tmp_path)
    (folder / "height_correction.pt").unlink()
    with pytest.raises(EngineError, match=r"height_correction\.pt is missing: the pipeline's .*model_index\.json "
                                          r"names it as the height correction"):
        ReconstructionPipeline.from_pretrained(folder)
    index = folder / INDEX
    good = json.loads(index.read_text())
    spoilt = {"not JSON": "{", "no 'aim2pc-pipeline' format": {**good, "format": "other"},
              "names no scheduler": {**good, "components": {k: v for k, v in good["components"].items()
                                                            if k != "scheduler"}},
              "a file name in the folder": {**good, "components": {**good["components"], "roofnet": {
                  **good["components"]["roofnet"], "file": "../roofnet_default.pt"}}},
              "64 lowercase hex digits": {**good, "components": {**good["components"], "roofnet": {
                  **good["components"]["roofnet"], "sha256": "abc"}}}}
    for words, content in spoilt.items():
        index.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(EngineError, match=f"{index} is not a pipeline index: .*{words}") as raised:
            ReconstructionPipeline.from_pretrained(folder)
        assert "\n" not in str(raised.value) and "save_pretrained" in str(raised.value)
    index.unlink()
    with pytest.raises(EngineError, match="is not a pipeline folder: it has no model_index.json"):
        ReconstructionPipeline.from_pretrained(folder)
    with pytest.raises(EngineError, match="pipeline folder not found"):
        ReconstructionPipeline.from_pretrained(tmp_path / "nowhere")


def test_save_pretrained_is_atomic_and_refuses_another_folder(shipped, tmp_path, monkeypatch):
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(EngineError, match="a folder with files and no model_index.json"):
        shipped.save_pretrained(other)
    assert [p.name for p in other.iterdir()] == ["keep.txt"]
    saved = shipped.save_pretrained(tmp_path / "saved")
    before = {p.name: p.read_bytes() for p in saved.iterdir()}

    def fails(path, correction):
        raise OSError(28, "No space left on device")

    import engine.pipeline

    monkeypatch.setattr(engine.pipeline, "write_height_correction", fails)
    with pytest.raises(EngineError, match="No space left"):
        shipped.save_pretrained(saved)
    assert {p.name: p.read_bytes() for p in saved.iterdir()} == before  # the old folder, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "saved"]  # and no half-written one
    without = ReconstructionPipeline.from_pretrained(roof_network=False)
    with pytest.raises(EngineError, match="it lacks the roof network"):
        without.save_pretrained(tmp_path / "partial")


@pytest.mark.slow
def test_reconstruct_takes_a_pipeline_folder(shipped, tmp_path):
    saved = shipped.save_pretrained(tmp_path / "saved")
    out = tmp_path / "house.ply"
    done = run_engine_cli("reconstruct", f"{SHADOW_HOUSE}.jpg", "--mask", f"{SHADOW_HOUSE}_mask.png", "--pipeline",
                          saved, "--points", 1000, "--gsd", SHADOW_GSD, "--sun-elevation", 35, "--height-correction",
                          "learned", "--out", out)
    assert done.returncode == 0, done.stderr
    points, _ = read_ply(out)
    np.testing.assert_array_equal(points, heights_reading(shipped).points)
    assert "shadow+shading+correction" in done.stdout
    (saved / "roofnet_default.pt").write_bytes(b"spoilt")
    done = run_engine_cli("reconstruct", EXAMPLE_IMAGE, "--pipeline", saved, "--out", tmp_path / "no.ply")
    assert done.returncode == 2 and "roofnet_default.pt" in done.stderr and "sha256" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "no.ply").exists()
