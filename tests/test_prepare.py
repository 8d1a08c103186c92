"""Dataset preparation end to end: synthetic buildings made here, and two real ones where ../shared is present."""
import json
import shutil

import numpy as np
import pytest

from engine.core.camera import IMAGE_SIZE, Letterbox
from engine.data.dataset import PreparedDataset
from engine.errors import EngineError
from engine.nets.camera_fit import bbox_iou, mask_bbox, projected_bbox
from engine.core.masks import polygon_mask
from engine.cli import main
from engine.data.prepare import prepare_dataset, read_label, split_of
from engine.roof.prior import BuildingPrior

from helpers import make_building

REAL_BUILDINGS = ("BJ39_500_098051_0020", "BJ39_500_098052_0024")
NPZ_KEYS = {"image", "mask", "sobel", "points", "centroid", "radius", "letterbox", "prior_centroid",
            "prior_radius", "camera_rule", "camera_orthographic", "camera_perspective", "roof_height", "roof_downhill"}
POINTS = 2000  # enough for the synthetic boxes, and fast


@pytest.fixture
def synthetic_source(tmp_path):
    source = tmp_path / "source"
    make_building(source, "HOUSE_A")
    make_building(source, "HOUSE_B", width=260, height=420, box=(40.0, 230.0, 60.0, 380.0), roof="hip")
    make_building(source, "HOUSE_C", width=300, height=300, box=(30.0, 270.0, 40.0, 250.0), roof="hip")
    return source


def test_synthetic_buildings_are_prepared(synthetic_source, tmp_path):
    out = tmp_path / "out"
    summary = prepare_dataset(synthetic_source, out, points=POINTS, workers=1, progress=False)
    assert summary["prepared"] == 3 and summary["skipped"] == []
    assert summary["cameras"]["orthographic"]["passed"] == 3
    # The perspective model cannot fit the gable house (see test_fitting.py); it fits the hip roofs.
    assert summary["cameras"]["perspective"]["passed"] == 2
    for model in ("orthographic", "perspective"):
        assert sum(summary["cameras"][model]["histogram"]["bbox_iou"]) == 3
    index = json.loads((out / "index.json").read_text())
    assert index["version"] == 2 and index["points"] == POINTS and index["size"] == IMAGE_SIZE
    assert [e["name"] for e in index["buildings"]] == ["HOUSE_A", "HOUSE_B", "HOUSE_C"]
    split = json.loads((out / "split.json").read_text())
    assert sorted(split["train"] + split["val"]) == ["HOUSE_A", "HOUSE_B", "HOUSE_C"]

    with np.load(out / "buildings" / "HOUSE_B.npz") as data:
        assert NPZ_KEYS <= set(data.files)
        assert data["image"].shape == (IMAGE_SIZE, IMAGE_SIZE, 3) and data["image"].dtype == np.uint8
        assert data["mask"].dtype == bool and data["sobel"].dtype == np.float16
        assert data["points"].shape == (POINTS, 3) and data["points"].dtype == np.float32
        assert np.linalg.norm(data["points"], axis=1).max() == pytest.approx(1.0, abs=1e-5)
        assert data["letterbox"].tolist() == [260, 420]
        # The cloud back in the building frame: x = column, y = -row, z = height, as the OBJ was written.
        building = data["points"] * data["radius"] + data["centroid"]
        assert building[:, 0].min() == pytest.approx(40.0, abs=0.5) and building[:, 0].max() == pytest.approx(230, abs=0.5)
        assert -building[:, 1].max() == pytest.approx(60.0, abs=0.5) and -building[:, 1].min() == pytest.approx(380, abs=0.5)
        assert building[:, 2].min() == pytest.approx(0.0, abs=1e-3) and building[:, 2].max() == pytest.approx(145, abs=3.0)
        # The inference frame comes from the mask alone and lands close to the truth's; through the
        # camera rule, the truth moved into that frame falls on the mask.
        assert data["prior_radius"] == pytest.approx(float(data["radius"]), rel=0.1)
        in_prior = (building - data["prior_centroid"]) / data["prior_radius"]
        rule_box = projected_bbox(in_prior, data["camera_rule"])
        assert bbox_iou(rule_box, mask_bbox(data["mask"])) > 0.95
        # ... and the prior is rebuilt exactly from what the sample keeps (the letterboxed mask and crop size).
        prior = BuildingPrior(data["mask"], Letterbox(*data["letterbox"].tolist()), count=POINTS)
        assert np.allclose(prior.camera, data["camera_rule"]) and np.allclose(prior.centroid, data["prior_centroid"])


def test_other_sizes_keep_cameras_in_the_camera_image(synthetic_source, tmp_path):
    out = tmp_path / "out"
    summary = prepare_dataset(synthetic_source, out, points=POINTS, size=112, workers=1, limit=2, progress=False)
    assert summary["cameras"]["orthographic"]["passed"] == 2
    with np.load(out / "buildings" / "HOUSE_B.npz") as data:
        assert data["image"].shape == (112, 112, 3) and data["mask"].shape == (112, 112)
        building = data["points"] * data["radius"] + data["centroid"]
        in_prior = (building - data["prior_centroid"]) / data["prior_radius"]
        rule_box = projected_bbox(in_prior, data["camera_rule"]) * (112 / IMAGE_SIZE)  # camera image -> 112 px
        assert bbox_iou(rule_box, mask_bbox(data["mask"])) > 0.93


def test_split_is_deterministic_by_name():
    names = [f"B{i:04d}" for i in range(400)]
    splits = [split_of(n) for n in names]
    assert splits == [split_of(n) for n in names]
    assert 20 < splits.count("val") < 60


def test_duplicated_face_does_not_cut_a_hole():
    vertices, faces = np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 40.0], [10.0, 40.0]]), [[0, 1, 2, 3], [0, 1, 2, 3]]
    mask = polygon_mask(vertices, faces, (60, 60))
    assert mask.sum() == polygon_mask(vertices, faces[:1], (60, 60)).sum() >= 40 * 30
    assert mask[10:40, 10:50].all()


def test_label_reading_drops_degenerate_faces_and_rejects_bad_ids(tmp_path):
    verts, faces = tmp_path / "a.verts", tmp_path / "a.faces"
    verts.write_text("0,0\n10,0\n10,10\n0,10\n")
    faces.write_text("0,1,2,3,0\n1,1,2\n")
    vertices, kept = read_label(verts, faces)
    assert kept == [[0, 1, 2, 3]] and vertices.shape == (4, 2)
    faces.write_text("0,1,9\n")
    with pytest.raises(EngineError, match="outside"):
        read_label(verts, faces)
    faces.write_text("1,1,2\n")
    with pytest.raises(EngineError, match="no face"):
        read_label(verts, faces)


def test_broken_buildings_are_skipped_and_reported(synthetic_source, tmp_path):
    (synthetic_source / "dt_roof_image" / "HOUSE_A.jpg").write_bytes(b"not a jpeg at all")
    (synthetic_source / "res_obj" / "HOUSE_C.obj").unlink()
    make_building(synthetic_source, "HOUSE_D")
    (synthetic_source / "dt_roof_label" / "HOUSE_D.faces").write_text("0,1\n")
    make_building(synthetic_source, "HOUSE_E")
    (synthetic_source / "res_obj" / "HOUSE_E.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    out = tmp_path / "out"
    summary = prepare_dataset(synthetic_source, out, points=POINTS, workers=1, progress=False)
    reasons = {item["name"]: item["reason"] for item in summary["skipped"]}
    assert set(reasons) == {"HOUSE_A", "HOUSE_C", "HOUSE_D", "HOUSE_E"}
    assert "cannot read image" in reasons["HOUSE_A"]
    assert "mesh missing" in reasons["HOUSE_C"]
    assert "no face" in reasons["HOUSE_D"]
    assert "degenerate" in reasons["HOUSE_E"]
    assert all("\n" not in reason for reason in reasons.values())
    assert summary["prepared"] == 1
    assert sorted(p.name for p in (out / "buildings").glob("*.npz")) == ["HOUSE_B.npz"]
    assert json.loads((out / "summary.json").read_text())["skipped"] == summary["skipped"]


def test_strict_fails_on_a_broken_input(synthetic_source, tmp_path, capsys):
    (synthetic_source / "dt_roof_image" / "HOUSE_A.jpg").write_bytes(b"\xff\xd8\xff broken")
    args = ["prepare", "--source", str(synthetic_source), "--out", str(tmp_path / "out"), "--points", str(POINTS),
            "--workers", "1", "--quiet"]
    assert main(args) == 0
    assert main(args + ["--strict"]) == 1
    assert "HOUSE_A" in capsys.readouterr().out


def test_interrupted_run_resumes(synthetic_source, tmp_path):
    out = tmp_path / "out"
    first = prepare_dataset(synthetic_source, out, points=POINTS, workers=1, limit=1, progress=False)
    assert first["prepared"] == 1
    written = out / "buildings" / "HOUSE_A.npz"
    stamp = written.stat().st_mtime_ns
    (out / "buildings" / ".HOUSE_B.npz.abc.tmp").write_bytes(b"half written")  # what a kill leaves
    summary = prepare_dataset(synthetic_source, out, points=POINTS, workers=1, progress=False)
    assert written.stat().st_mtime_ns == stamp
    assert summary["resumed"] == 1 and summary["written"] == 2 and summary["prepared"] == 3
    assert not list((out / "buildings").glob("*.tmp"))
    names = [e["name"] for e in json.loads((out / "index.json").read_text())["buildings"]]
    assert names == ["HOUSE_A", "HOUSE_B", "HOUSE_C"]


def test_bad_top_level_input_is_one_clear_error(tmp_path, capsys):
    with pytest.raises(EngineError, match="not found"):
        prepare_dataset(tmp_path / "nowhere", tmp_path / "out", progress=False)
    (tmp_path / "flat").mkdir()
    with pytest.raises(EngineError, match="layout"):
        prepare_dataset(tmp_path / "flat", tmp_path / "out", progress=False)
    assert main(["prepare", "--source", str(tmp_path / "flat"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err


def test_prepared_dataset_reader(synthetic_source, tmp_path):
    out = tmp_path / "out"
    prepare_dataset(synthetic_source, out, points=POINTS, workers=1, progress=False)
    everything = PreparedDataset(out, split=None)
    assert len(everything) == 3 and everything.names == ["HOUSE_A", "HOUSE_B", "HOUSE_C"]
    sample = everything[1]
    assert sample["name"] == "HOUSE_B" and NPZ_KEYS <= set(sample)
    train, val = PreparedDataset(out, "train"), PreparedDataset(out, "val")
    assert sorted(train.names + val.names) == everything.names
    assert len(PreparedDataset(out, split=None, limit=2)) == 2
    with pytest.raises(EngineError, match="not a prepared dataset"):
        PreparedDataset(tmp_path)


@pytest.mark.slow
def test_real_buildings(shared_dataset, tmp_path):
    source = tmp_path / "source"
    for name in REAL_BUILDINGS:
        for part, suffixes in (("dt_roof_image", (".jpg",)), ("dt_roof_label", (".verts", ".faces")),
                               ("res_obj", (".obj",))):
            (source / part).mkdir(parents=True, exist_ok=True)
            for suffix in suffixes:
                shutil.copy(shared_dataset / part / f"{name}{suffix}", source / part / f"{name}{suffix}")
    out = tmp_path / "out"
    summary = prepare_dataset(source, out, workers=2, progress=False)  # the full 10,000 points, two workers
    assert summary["prepared"] == 2 and not summary["skipped"]
    for entry in json.loads((out / "index.json").read_text())["buildings"]:
        for model in ("orthographic", "perspective"):
            camera = entry["cameras"][model]
            assert camera["passed"] and camera["bbox_iou"] > 0.93 and camera["mask_iou"] > 0.93, (entry["name"], model)
