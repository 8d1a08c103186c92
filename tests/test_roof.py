"""The roof network's pieces: the true height field, the field's extrusion, the layout upgrade, training
and resume, the automatic mask, and the flags a checkpoint cannot honour."""
import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO, house_mesh, make_building, train_then_sigterm
from engine.core.camera import Letterbox
from engine.data.dataset import PreparedDataset
from engine.errors import EngineError
from engine.data.prepare import prepare_dataset
from engine.core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from engine.roof.prior import sample_building
from engine.roof.truth import mesh_roof_field, rasterise_roof

GABLE_BOX = (60.0, 200.0, 50.0, 130.0)  # columns 60..200, rows 50..130: ridge along x at row 90, to the walls


def gable_polygons(box=GABLE_BOX, roof="gable"):
    vertices, faces, _, _ = house_mesh(*box, roof=roof)
    building = np.stack([vertices[:, 0], -vertices[:, 1], vertices[:, 2]], axis=1)  # (col, -row, height)
    return [building[face] for face in faces]


def test_true_height_field_of_a_gable_house_is_right_at_known_pixels():
    box = Letterbox(width=260, height=180, size=260)  # scale 1, so square pixels are source pixels (+ offset)
    height, downhill = rasterise_roof(gable_polygons(), box)
    oy = box.offset_y
    # Pixel centres are sampled; a pixel that only touches a face's edge takes that face's value there.
    assert height[oy + 87, 130] == pytest.approx(RIDGE_HEIGHT - 70 * 2.5 / 40, abs=0.05)  # beside the ridge
    assert height[oy + 90, 130] == pytest.approx(RIDGE_HEIGHT, abs=0.05)  # on the ridge
    assert height[oy + 50, 130] == pytest.approx(EAVE_HEIGHT + 70 * 0.5 / 40, abs=0.05)  # at the north eave
    assert height[oy + 87, 60] == pytest.approx(RIDGE_HEIGHT - 70 * 2.5 / 40, abs=0.05)  # the gable end keeps it
    assert height[oy + 70, 100] == pytest.approx(EAVE_HEIGHT + 70 * 20.5 / 40, abs=0.05)  # halfway up
    assert height[oy + 40, 130] == 0 and height[oy + 90, 40] == 0  # off the building
    # Downhill runs to the nearer eave: up the image (row decreasing) north of the ridge, down it south.
    np.testing.assert_allclose(downhill[oy + 70, 100], [0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(downhill[oy + 110, 100], [0.0, 1.0], atol=1e-6)


def test_true_height_field_of_a_written_obj_and_a_letterbox(tmp_path):
    make_building(tmp_path, "GABLE")
    box = Letterbox(width=260, height=180)  # 224 px: scale 224/260
    height, _ = mesh_roof_field(tmp_path / "res_obj" / "GABLE.obj", box)
    u, v = box.to_square(130.0, 90.0)
    assert height[int(v), int(u)] == pytest.approx(RIDGE_HEIGHT, abs=2.5)
    assert height.max() <= RIDGE_HEIGHT + 1e-3 and (height > 0).sum() == pytest.approx(140 * 80 * box.scale ** 2, rel=0.05)


def test_extruded_gable_field_has_vertical_gable_walls_up_to_the_roof():
    mask = np.zeros((100, 160), dtype=bool)
    mask[20:80, 20:140] = True
    rows = np.arange(100)[:, None].repeat(160, axis=1)
    gable = np.where(mask, 75.0 + 70.0 * (1 - np.abs(rows + 0.5 - 50.0) / 30.0), 0.0)
    points = sample_building(mask, gable, 20000, seed=1)
    end_wall = np.abs(points[:, 0] - 20.5) < 1e-9  # the west gable wall, exactly on the outline's pixel centres
    assert end_wall.sum() > 100
    # The wall's top follows the roof: near the ridge it reaches far above the eaves, at the corners it does not.
    near_ridge = end_wall & (np.abs(-points[:, 1] - 50) < 3)
    near_corner = end_wall & (np.abs(-points[:, 1] - 21) < 3)
    assert points[near_ridge, 2].max() > 135 and points[near_corner, 2].max() < 85
    hip = sample_building(mask, gable, 20000, seed=1, wall_height=75.0)  # the old rule: walls at the eaves
    assert hip[np.abs(hip[:, 0] - 20.5) < 1e-9, 2].max() <= 75.0


def test_an_older_prepared_folder_gets_its_message_and_prepare_upgrades_it(tmp_path):
    source, out = tmp_path / "source", tmp_path / "out"
    make_building(source, "HOUSE_A")
    prepare_dataset(source, out, points=500, workers=1, progress=False)
    npz = out / "buildings" / "HOUSE_A.npz"
    with np.load(npz) as data:
        before = {key: data[key] for key in data.files}
    # Make it a version-1 folder: no roof rasters, index version 1.
    np.savez_compressed(npz, **{k: v for k, v in before.items() if not k.startswith("roof_")})
    index = json.loads((out / "index.json").read_text())
    (out / "index.json").write_text(json.dumps({**index, "version": 1}))
    with pytest.raises(EngineError, match="layout version 1.*python -m engine prepare.*upgrades it in place"):
        PreparedDataset(out)
    summary = prepare_dataset(source, out, points=500, workers=1, progress=False)
    assert summary["written"] == 1
    after = PreparedDataset(out, split=None)[0]
    for key, value in before.items():  # everything kept, the rasters added back identically
        np.testing.assert_array_equal(after[key], value)


@pytest.mark.slow
def test_roof_network_trains_logs_its_curve_and_resumes(synthetic_prepared, tmp_path):
    from engine.training.roofnet import train_roofnet
    from engine.training.settings import RoofNetTraining
    from engine.nets.roofnet import RoofNetConfig
    from engine.nets.checkpoints import load_roofnet

    tiny = RoofNetConfig(resolution=56, widths=(8, 16), groups=4)
    out = tmp_path / "run"
    training = RoofNetTraining(data=synthetic_prepared, steps=4, batch_size=2, network=tiny, validate_buildings=1)
    train_roofnet(out, training, stop_after=2)
    state = torch.load(out / "state.pt", weights_only=True)
    assert state["step"] == 2
    with pytest.raises(EngineError, match="--resume"):
        train_roofnet(out, training)
    # A resume must see the same data: on other data it would go on with what it was given.
    other = tmp_path / "other"
    shutil.copytree(synthetic_prepared, other)
    with pytest.raises(EngineError, match="--resume: .* was trained with --data .*, not .*other: give its --data"):
        train_roofnet(out, {"data": other, "validate_buildings": 1}, resume=True)
    assert torch.load(out / "state.pt", weights_only=True)["step"] == 2
    train_roofnet(out, {"data": synthetic_prepared, "validate_buildings": 1}, resume=True)
    assert torch.load(out / "state.pt", weights_only=True)["step"] == 4
    curve = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    last = [row for row in curve if "val_mask_iou" in row][-1]
    assert last["step"] == 4 and 0 <= last["val_mask_iou"] <= 1 and last["cpu_minutes"] > 0
    model = load_roofnet(out / "roofnet.pt")
    assert model.config == tiny


def test_a_generated_building_is_taught_with_its_own_eave_and_top(tmp_path):
    """Its meta/NAME.json levels (metres over the GSD) replace the RoofGraphDataset's 75 and 145 pixels."""
    from engine.training.roofnet import load_split

    source, out = tmp_path / "source", tmp_path / "out"
    make_building(source, "syn1_000000", eave=80.0, ridge=200.0)  # rows 50..130: ridge at row 90
    (source / "meta").mkdir()
    (source / "meta" / "syn1_000000.json").write_text(json.dumps(
        {"roof": "gable", "gsd_m": 0.05, "levels": {"ground_m": 0.0, "eave_m": 4.0, "top_m": 10.0}}))
    prepare_dataset(source, out, points=500, workers=1, progress=False)
    item = PreparedDataset(out, split=None)[0]
    np.testing.assert_allclose(item["roof_levels"], [80.0, 200.0])
    relative = load_split(out, None)["relative"][0, 0].numpy()
    box = Letterbox(width=260, height=180)
    col, ridge_row = (int(v[0]) for v in box.to_square(np.array([130.0]), np.array([90.0])))
    _, slope_row = (int(v[0]) for v in box.to_square(np.array([130.0]), np.array([70.0])))  # halfway up the slope
    assert relative[ridge_row, col] > 0.95
    assert abs(relative[slope_row, col] - 0.5) < 0.06
    assert (relative >= 0).all() and (relative <= 1).all()


def test_the_refinement_learns_a_generated_building_on_the_training_levels(tmp_path):
    """Its eaves (80 px) go to the 75 px the start is built with, its top (200 px) to 145 px, the ground
    stays at 0: reconstruct works in that frame and --gsd with heights maps it back."""
    from engine.training.refinement import training_truth

    source, out = tmp_path / "source", tmp_path / "out"
    make_building(source, "syn1_000000", eave=80.0, ridge=200.0)
    (source / "meta").mkdir()
    (source / "meta" / "syn1_000000.json").write_text(json.dumps(
        {"roof": "gable", "gsd_m": 0.05, "levels": {"ground_m": 0.0, "eave_m": 4.0, "top_m": 10.0}}))
    prepare_dataset(source, out, points=2000, workers=1, progress=False)
    item = PreparedDataset(out, split=None)[0]
    own = item["points"].astype(np.float64) * float(item["radius"]) + item["centroid"]
    mapped = training_truth(item)
    np.testing.assert_allclose(mapped[:, :2], own[:, :2])
    assert abs(mapped[:, 2].max() - RIDGE_HEIGHT) < 1.0 and abs(mapped[:, 2].min()) < 1e-3
    on_the_eaves = (own[:, 2] > 79.0) & (own[:, 2] <= 80.0)  # the walls' top
    np.testing.assert_allclose(mapped[on_the_eaves, 2], EAVE_HEIGHT * own[on_the_eaves, 2] / 80.0, atol=1e-3)
    del item["roof_levels"]  # a RoofGraphDataset building is on these levels already
    np.testing.assert_allclose(training_truth(item), own)


@pytest.mark.slow
def test_fine_tuning_starts_from_its_checkpoint_and_adds_every_extra_building(synthetic_prepared, tmp_path):
    from engine.training.roofnet import load_training_set, train_roofnet
    from engine.training.settings import RoofNetTraining
    from engine.nets.roofnet import RoofNet, RoofNetConfig
    from engine.nets.checkpoints import load_roofnet, save_roofnet

    tiny = RoofNetConfig(resolution=56, widths=(8, 16), groups=4)
    torch.manual_seed(3)
    save_roofnet(tmp_path / "start.pt", RoofNet(tiny))
    train, base_count = load_training_set(synthetic_prepared)
    assert len(train["image"]) == base_count == 3  # the train split
    # The prepared folder's every building (3 train + 1 val) joins when it is extra data, after the train split.
    train, base_count = load_training_set(synthetic_prepared, [synthetic_prepared])
    assert (len(train["image"]), base_count) == (3 + 4, 3)
    train_roofnet(tmp_path / "run", RoofNetTraining(data=synthetic_prepared, steps=2, batch_size=2, lr=0.0,
                                                    validate_buildings=0, extra_data=[synthetic_prepared],
                                                    init=tmp_path / "start.pt"), stop_after=1)
    # A resume must see the same generated data: without it, the run would go on with the dataset alone.
    with pytest.raises(EngineError, match="--resume: .* was trained with --extra-data .*, not \\(none\\)"):
        train_roofnet(tmp_path / "run", {"data": synthetic_prepared, "extra_data": []}, resume=True)
    train_roofnet(tmp_path / "run", {"data": synthetic_prepared, "extra_data": [synthetic_prepared]}, resume=True)
    assert torch.load(tmp_path / "run" / "state.pt", weights_only=True)["step"] == 2
    start, tuned = load_roofnet(tmp_path / "start.pt"), load_roofnet(tmp_path / "run" / "roofnet.pt")
    assert tuned.config == tiny  # the configuration comes from the checkpoint
    for key, value in start.state_dict().items():  # at a learning rate of 0 the weights stay the start's
        torch.testing.assert_close(tuned.state_dict()[key], value)


def test_extra_share_sets_how_much_of_each_batch_is_extra_data():
    from engine.training.roofnet import draw_indices

    generator = torch.Generator().manual_seed(0)
    rows = torch.cat([draw_indices(generator, 16, 300, 450, 0.15) for _ in range(500)])
    assert 0.13 < (rows >= 300).float().mean() < 0.17
    assert rows.min() >= 0 and rows.max() < 450
    assert (draw_indices(generator, 4000, 300, 450, 0.0) < 300).all()  # what --extra-until leaves: data alone
    assert 0.30 < (draw_indices(generator, 4000, 300, 450, None) >= 300).float().mean() < 0.37  # by count: 1/3


def test_generated_rows_can_weigh_their_height_error_by_the_rise(synthetic_prepared):
    from engine.data.dataset import PreparedDataset
    from engine.training.roofnet import height_weights, load_split, roof_losses
    from engine.roof.truth import building_levels

    # The rise is the relative height's unit in the normalised frame: (top - eave) / radius.
    rise = load_split(synthetic_prepared, None)["rise"]
    for item, value in zip(PreparedDataset(synthetic_prepared, split=None), rise):
        eave, top = building_levels(item)
        assert float(value) == pytest.approx((top - eave) / item["radius"], rel=1e-5)
    # Dataset rows keep 1; generated rows share their total weight in proportion to their rise.
    rise = torch.tensor([0.3, 0.3, 0.05, 0.45, 0.25])
    assert height_weights(rise, 2, "rise").tolist() == pytest.approx([1, 1, 0.2, 1.8, 1.0])
    assert height_weights(rise, 2, "even").tolist() == [1.0] * 5
    # A pixel that looks alike on two flat roofs (true 0, a parapet's rise) and a shed (true 0.5, metres of
    # rise): L1 settles on the flat roofs' 0 when they count as much, on the shed's 0.5 when weighted by rise.
    guesses = torch.linspace(0.0, 1.0, 101)
    errors = (guesses[:, None] - torch.tensor([0.0, 0.0, 0.5])[None]).abs()
    weights = height_weights(torch.tensor([0.05, 0.05, 0.4]), 0, "rise")
    assert float(guesses[errors.sum(1).argmin()]) == pytest.approx(0.0)
    assert float(guesses[(errors * weights).sum(1).argmin()]) == pytest.approx(0.5)
    # roof_losses applies the weights row by row: errors 0.1 and 0.3 at one pixel each, weighted 0.5 and 1.5.
    size = 4
    batch = {"mask": torch.ones(2, 1, size, size), "relative": torch.zeros(2, 1, size, size),
             "downhill": torch.zeros(2, 2, size, size), "roof": torch.zeros(2, 1, size, size),
             "height_weight": torch.tensor([0.5, 1.5])}
    batch["roof"][:, :, 0, 0] = 1
    outputs = {"mask": torch.zeros(2, 1, size, size), "relative_height": torch.zeros(2, 1, size, size),
               "downhill": torch.zeros(2, 2, size, size)}
    outputs["relative_height"][0], outputs["relative_height"][1] = 0.1, 0.3
    assert float(roof_losses(outputs, batch)["height"]) == pytest.approx((0.5 * 0.1 + 1.5 * 0.3) / 2)


@pytest.mark.slow
def test_generated_rows_can_be_capped_in_how_hard_they_pull(synthetic_prepared, tmp_path):
    from engine.training.roofnet import capped_step, load_training_set, roof_losses, train_roofnet
    from engine.training.settings import RoofNetTraining
    from engine.nets.roofnet import RoofNet, RoofNetConfig, network_inputs
    from engine.nets.checkpoints import load_roofnet, save_roofnet

    torch.manual_seed(2)
    model = RoofNet(RoofNetConfig(resolution=56, widths=(8, 16), groups=4))
    train, base_count = load_training_set(synthetic_prepared, [synthetic_prepared])
    rows = torch.tensor([0, 1, 2, 3, 4])  # three dataset rows, two generated ones
    batch = {key: value[rows] for key, value in train.items() if key != "rise"}
    batch["image"] = batch["image"].float() / 255.0
    extra = rows >= base_count
    inputs = network_inputs(batch["image"], batch["mask"], 56, torch.tensor([True, False, True, False, True]))

    def step_gradient(cap):
        model.zero_grad(set_to_none=True)
        capped_step(model, inputs, batch, extra, cap)
        return torch.cat([parameter.grad.flatten() for parameter in model.parameters()])

    def rows_gradient(chosen):
        model.zero_grad(set_to_none=True)
        part = {key: value[chosen] for key, value in batch.items()}
        sum(roof_losses(model(inputs[chosen]), part).values()).backward()
        return torch.cat([parameter.grad.flatten() for parameter in model.parameters()])

    dataset, generated = rows_gradient(~extra), rows_gradient(extra)
    # A cap the generated rows never reach: each source's mean gradient, weighed by its share of the rows.
    torch.testing.assert_close(step_gradient(1e9), 0.6 * dataset + 0.4 * generated)
    # A cap of 0: the generated rows do not pull at all.
    torch.testing.assert_close(step_gradient(0.0), 0.6 * dataset)
    # A cap it reaches: the generated rows' pull is scaled to the cap times the dataset rows' norm, in its
    # own direction.
    cap = 0.5 * float(generated.norm() / dataset.norm())
    part = step_gradient(cap) - 0.6 * dataset
    torch.testing.assert_close(part.norm() / 0.4, 0.5 * generated.norm())
    assert torch.nn.functional.cosine_similarity(part, generated, dim=0) > 0.999
    # A run takes its steps so (the cap is saved with the mixing settings) and a bad cap is refused.
    save_roofnet(tmp_path / "start.pt", model)
    runs = {}
    for name, cap in (("plain", None), ("capped", 1e-6)):
        train_roofnet(tmp_path / name, RoofNetTraining(data=synthetic_prepared, steps=3, batch_size=4,
                                                       validate_buildings=0, extra_data=[synthetic_prepared],
                                                       extra_share=0.5, extra_gradient_cap=cap,
                                                       init=tmp_path / "start.pt"))
        assert torch.load(tmp_path / name / "state.pt", weights_only=True)["training"]["extra_gradient_cap"] == cap
        runs[name] = load_roofnet(tmp_path / name / "roofnet.pt").state_dict()
    assert any(not torch.equal(runs["capped"][key], value) for key, value in runs["plain"].items())
    with pytest.raises(EngineError, match="--extra-gradient-cap -1.0 is not a ratio"):
        train_roofnet(tmp_path / "bad", {"data": synthetic_prepared, "steps": 2, "extra_data": [synthetic_prepared],
                                         "extra_gradient_cap": -1.0})
    with pytest.raises(EngineError, match="--extra-gradient-cap: these mix in generated data"):
        train_roofnet(tmp_path / "bad", {"data": synthetic_prepared, "steps": 2, "extra_gradient_cap": 1.0})
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_a_fine_tune_stopped_by_a_signal_says_so_and_resumes(synthetic_prepared, tmp_path):
    from engine.training.roofnet import train_roofnet

    # A fine-tune whose log says "roof network written" counts as finished: a stopped one must not say it.
    ended = train_then_sigterm(["train-roof", "--data", synthetic_prepared, "--out", tmp_path / "run", "--steps",
                                "100000", "--batch", "2", "--resolution", "56", "--validate-buildings", "0",
                                "--checkpoint-minutes", "0.001"], tmp_path / "run" / "state.pt")
    assert ended.returncode == 130, ended.stderr
    assert "roof network written" not in ended.stdout
    assert "give the same command with --resume to continue it" in ended.stderr
    stopped = torch.load(tmp_path / "run" / "state.pt", weights_only=True)["step"]
    assert 0 < stopped < 100000
    train_roofnet(tmp_path / "run", resume=True, stop_after=stopped + 1)
    assert torch.load(tmp_path / "run" / "state.pt", weights_only=True)["step"] == stopped + 1


def test_fine_tuning_rejects_a_bad_share_until_or_height_weight(synthetic_prepared, tmp_path):
    from engine.errors import EngineError
    from engine.training.roofnet import train_roofnet

    for bad in ({"extra_share": 1.5}, {"extra_until": -0.1}, {"extra_height_weight": "area"}):
        with pytest.raises(EngineError, match="fraction|unknown"):
            train_roofnet(tmp_path / "run", {"data": synthetic_prepared, "steps": 2, **bad})
    assert not (tmp_path / "run").exists()
    # Mixing options without generated data to mix in would be ignored: they are refused instead.
    with pytest.raises(EngineError, match="no --extra-data"):
        train_roofnet(tmp_path / "run", {"data": synthetic_prepared, "steps": 2, "extra_until": 0.5})
    with pytest.raises(EngineError, match="--extra-height-weight: these mix in generated data"):
        train_roofnet(tmp_path / "run", {"data": synthetic_prepared, "steps": 2, "extra_height_weight": "rise"})
    assert not (tmp_path / "run").exists()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def test_shipped_roof_network_finds_the_example_mask(tmp_path):
    out = tmp_path / "mask.png"
    done = run_cli("segment", EXAMPLE_IMAGE, "--out", out)
    assert done.returncode == 0, done.stderr
    found = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE) > 127
    truth = cv2.imread(str(EXAMPLE_MASK), cv2.IMREAD_GRAYSCALE) > 127
    assert found.shape == truth.shape
    # The first network (RoofGraphDataset only) reached 0.75 here, taking in the driveway beside the house;
    # the shipped one, fine-tuned with generated buildings, 0.983 (docs/results.md, bench/results/mask_robustness.py).
    assert (found & truth).sum() / (found | truth).sum() >= 0.9


@pytest.mark.slow
def test_reconstruct_without_a_mask_runs_end_to_end(tmp_path):
    from engine.core.files import read_ply

    out = tmp_path / "house.ply"
    done = run_cli("reconstruct", EXAMPLE_IMAGE, "--points", 2000, "--out", out)
    assert done.returncode == 0, done.stderr
    points, _ = read_ply(out)
    truth = cv2.imread(str(EXAMPLE_MASK), cv2.IMREAD_GRAYSCALE) > 127
    rows, cols = np.nonzero(truth)
    assert points.shape == (2000, 3)
    assert cols.min() - 10 < np.percentile(points[:, 0], 1) and np.percentile(points[:, 0], 99) < cols.max() + 10
    assert points[:, 2].max() > 0.8 * RIDGE_HEIGHT


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["blank", "uniform"])
def test_an_image_without_a_building_exits_2_with_one_line_and_writes_nothing(tmp_path, kind):
    image = np.zeros((200, 240, 3), np.uint8) if kind == "blank" else np.full((200, 240, 3), (90, 140, 90), np.uint8)
    path = tmp_path / f"{kind}.png"
    cv2.imwrite(str(path), image)
    for command in (("reconstruct", path, "--points", 500, "--out", tmp_path / "out.ply"),
                    ("segment", path, "--out", tmp_path / "mask.png")):
        done = run_cli(*command)
        assert done.returncode == 2
        assert len(done.stderr.strip().splitlines()) == 1 and "no building found" in done.stderr and "--mask" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_flags_the_default_checkpoint_cannot_honour_exit_2_with_what_it_supports(tmp_path):
    done = run_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--sampler", "ddpm", "--steps", 1000,
                   "--out", tmp_path / "out.ply")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert "cannot be honoured" in done.stderr and "1 to 1 steps" in done.stderr
    assert not (tmp_path / "out.ply").exists()
