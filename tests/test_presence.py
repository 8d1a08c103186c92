"""The roof network's presence head: trained apart on the frozen network (engine.training.presence), carried in
its checkpoint, and the shipped one refusing photos with no building without refusing real houses."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from helpers import EXAMPLE_IMAGE, REPO
from engine.core.imaging import read_image
from engine.data.realworld import synthetic_negatives
from engine.errors import EngineError
from engine.nets.checkpoints import load_roofnet, save_roofnet
from engine.nets.roofnet import RoofNet, RoofNetConfig
from engine.roof.reading import averaged_reads, centre_buildings
from engine.training.presence import VALIDATION_REFUSALS, fit_head, operating_point

REALWORLD = REPO.parent / "shared" / "realworld"


@pytest.fixture(scope="module")
def roofnet():
    return load_roofnet(None)


def test_a_fit_head_separates_what_it_was_shown_and_the_operating_point_refuses_at_most_its_share():
    generator = torch.Generator().manual_seed(0)
    channels = 8
    width = 2 * channels + 3
    buildings = torch.randn(400, width, generator=generator) + 1.5
    empty = torch.randn(400, width, generator=generator) - 1.5
    head = fit_head(torch.cat([buildings, empty]), torch.cat([torch.ones(400), torch.zeros(400)]), channels, 0)
    with torch.no_grad():
        building_scores, empty_scores = torch.sigmoid(head(buildings)).numpy(), torch.sigmoid(head(empty)).numpy()
    threshold = operating_point([(building_scores, VALIDATION_REFUSALS), (building_scores[:100], 0.05)])
    assert 0 < threshold and np.mean(building_scores < threshold) <= VALIDATION_REFUSALS
    assert np.mean(building_scores[:100] < threshold) <= 0.05
    assert np.mean(empty_scores < threshold) > 0.95


def test_a_network_with_a_presence_head_keeps_it_and_its_threshold_through_its_checkpoint(tmp_path):
    config = RoofNetConfig(resolution=32, widths=(8, 16), groups=4, output_size=64, presence_head=True,
                           presence_threshold=0.3)
    network = RoofNet(config).eval()
    save_roofnet(tmp_path / "roofnet.pt", network)
    loaded = load_roofnet(tmp_path / "roofnet.pt")
    squares = [np.full((64, 64, 3), value, np.uint8) for value in (40, 200)]
    probabilities, presences = averaged_reads(network, squares)
    again, loaded_presences = averaged_reads(loaded, squares)
    assert loaded.config.presence_threshold == 0.3 and presences.shape == (2,)
    assert np.array_equal(presences, loaded_presences) and np.array_equal(probabilities, again)
    assert averaged_reads(RoofNet(RoofNetConfig(resolution=32, widths=(8, 16), groups=4, output_size=64)),
                          squares)[1] is None  # no head, no presence: the mask's own stands


def test_a_presence_head_leaves_the_mask_and_roof_of_the_network_it_was_given_as_they_were():
    plain = RoofNet(RoofNetConfig(resolution=32, widths=(8, 16), groups=4, output_size=64)).eval()
    headed = RoofNet(RoofNetConfig(resolution=32, widths=(8, 16), groups=4, output_size=64, presence_head=True))
    missing = headed.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(key.startswith("presence.") for key in missing)
    inputs = torch.randn(2, 5, 32, 32, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        before, after = plain(inputs), headed.eval()(inputs)
    assert set(after) == set(before) | {"presence"} and after["presence"].shape == (2,)
    assert all(torch.equal(before[name], after[name]) for name in before)


def test_the_shipped_network_has_a_presence_head_and_refuses_drawn_ground_with_no_building(roofnet):
    assert roofnet.config.presence_head and roofnet.config.presence_threshold > 0
    refused = 0
    images = [image for _, image in synthetic_negatives(10, seed=0)]
    for image in images:
        try:
            centre_buildings(roofnet, [image])
        except EngineError as error:
            assert "no building found at the centre" in str(error)
            refused += 1
    assert refused >= 9  # the bench (bench.robustness.imagery) measures the share on 50 of them


def test_the_shipped_network_keeps_the_example_and_every_house_of_the_real_sets(roofnet):
    found = centre_buildings(roofnet, [read_image(EXAMPLE_IMAGE)])[0]
    assert found.presence >= roofnet.config.presence_threshold
    folders = [folder for folder in ("ign_bresse", "ign_montpellier") if (REALWORLD / folder / "crops").is_dir()]
    if not folders:
        pytest.skip("../shared/realworld is not beside this checkout")
    crops = [path for folder in folders for path in sorted((REALWORLD / folder / "crops").glob("*.png"))
             if not path.stem.endswith("_mask")]
    assert len(crops) == 9
    for path in crops:
        centre_buildings(roofnet, [read_image(path)], names=[path.name])  # refusing raises, naming the crop


def test_the_presence_figures_travel_in_the_shipped_checkpoint():
    from engine.nets.checkpoints import read_roofnet

    figures = read_roofnet(None)[1]["extra"]["presence"]
    print(json.dumps(figures))
    assert figures["presence_threshold"] == load_roofnet(None).config.presence_threshold
    assert figures["validation_refused"] <= VALIDATION_REFUSALS


@pytest.mark.bench
def test_the_presence_sweep_counts_refusals_per_set_from_an_imagery_json(tmp_path, capsys):
    from bench.robustness.presence_sweep import main

    def readings(*presences):
        return {"ious": [0.9] * len(presences), "presences": list(presences)}

    imagery = {"readings": {
        "validation": {"none": readings(0.99, 0.95, 0.5, 0.05)},
        "realworld_held_out": {"rio": readings(None, 0.2), "kampala": readings(0.8, 0.9)},
        "real_crops": {"ign_bresse, centred, GSD given": readings(0.3),
                       "rio, centred, GSD given": readings(0.01, 0.7, 0.9),
                       "all, centred, GSD given: the centred disc, no look": readings(1.0),
                       "ign_bresse, off-centre 16-bit grey, no GSD": readings(0.6)},
        "no_building": {"noise": readings(None, 0.0), "real tiles, no building near the centre": readings(0.4, 0.01)}}}
    (tmp_path / "imagery.json").write_text(json.dumps(imagery))
    assert main([str(tmp_path / "imagery.json"), "--thresholds", "0.1", "0.35"]) == 0
    rows = [line.split(" | ") for line in capsys.readouterr().out.splitlines()]
    assert "validation split (4)" in rows[0][1] and "(18)" not in rows[0][5]
    assert rows[2][1:] == ["25.0%", "25.0%", "25.0%", "0.0%", "0.0%", "100.0%", "50.0% |"]
    assert rows[3][1:] == ["25.0%", "50.0%", "50.0%", "0.0%", "50.0%", "100.0%", "50.0% |"]
    assert main([str(tmp_path / "missing.json")]) == 2


def test_train_presence_refuses_a_bad_seed_an_output_that_is_a_file_and_writing_over_its_network(tmp_path):
    (tmp_path / "taken").write_text("a file")
    network = tmp_path / "run" / "roofnet.pt"
    network.parent.mkdir()
    network.write_bytes(b"not looked at")
    for flags, said in ((["--out", tmp_path / "new", "--seed", "-1"], "--seed -1 is out of range"),
                        (["--out", tmp_path / "taken"], "is a file, not a folder"),
                        (["--out", network.parent, "--roof-checkpoint", network], "holds the roof network")):
        done = subprocess.run([sys.executable, "-m", "engine", "train-presence", "--data", tmp_path / "none",
                               "--real-data", tmp_path / "none", *map(str, flags)], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 2 and said in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert network.read_bytes() == b"not looked at" and not (tmp_path / "new").exists()
