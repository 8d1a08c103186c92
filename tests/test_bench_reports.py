"""engine.training.statistics and bench/experiments/pool_seeds.py: the figures of several seeds averaged per
building before the mixes are paired with their twins, on real report files laid out as
bench/experiments/roofnet_synthetic_mix.sh writes them; the promote rule's "worse beyond noise"."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from helpers import REPO
from engine.errors import EngineError
from engine.training.statistics import (GENERATED_METRICS, METRICS, compare, mean_generated, mean_report, paired,
                                        worse_beyond_noise)


pytestmark = pytest.mark.bench


def run_pool_seeds(*arguments):
    """bench/experiments/pool_seeds.py run as the bench runs it, from the repository root."""
    return subprocess.run([sys.executable, "-m", "bench.experiments.pool_seeds", *map(str, arguments)], cwd=REPO,
                          capture_output=True, text=True)


def reports(run):
    return {kind: json.loads((run / "roof_tables" / f"metrics_{kind}.json").read_text())
            for kind in ("label", "network")}


def generated(run):
    """The mix's generated-set report as {name: (roof, twin row, mix row)}."""
    return {row["name"]: (row["roof"], row["twin"], row["mix"])
            for row in json.loads((run / "synthetic_roofs.json").read_text())["per_building"]}


def write_run(run, scores, masks=("label", "network")):
    """A run folder's validation reports: building name -> F@0.02 (the other figures follow from it)."""
    for kind in masks:
        rows = [{"name": name, "start": {metric: value for metric in METRICS}}
                | ({"mask_iou": value} if kind == "network" else {}) for name, value in scores.items()]
        (run / "roof_tables").mkdir(parents=True, exist_ok=True)
        (run / "roof_tables" / f"metrics_{kind}.json").write_text(json.dumps({"per_building": rows}))


def write_generated(run, twin, mix, roofs):
    """The mix's generated-set report, which holds its twin's scores too (labels "twin", then "mix")."""
    run.mkdir(parents=True, exist_ok=True)
    rows = [{"name": name, "roof": roofs[name], "twin": dict.fromkeys(GENERATED_METRICS, twin[name]),
             "mix": dict.fromkeys(GENERATED_METRICS, mix[name])} for name in twin]
    (run / "synthetic_roofs.json").write_text(json.dumps(
        {"by_roof": {"all": {"buildings": len(rows), "hip": {}, "oracle_field": {}, "twin": {}, "mix": {}}},
         "per_building": rows}))


def test_seeds_are_averaged_per_building_before_the_pairing(tmp_path, capsys):
    roofs = {"a": "flat", "b": "shed", "c": "shed"}
    twins = [{"a": 0.5, "b": 0.6, "c": 0.7}, {"a": 0.7, "b": 0.6, "c": 0.5}]
    mixes = [{"a": 0.6, "b": 0.6, "c": 0.4}, {"a": 0.8, "b": 0.9, "c": 0.6}]
    pairs = []
    for seed, (twin, mix) in enumerate(zip(twins, mixes)):
        base, run = tmp_path / f"base{seed}", tmp_path / f"mix{seed}"
        write_run(base, twin)
        write_run(run, mix)
        write_generated(run, twin, mix, roofs)
        pairs.append((base, run))
    # Per building, the mean over the seeds: twins a 0.6, b 0.6, c 0.6; mixes a 0.7, b 0.75, c 0.5. The
    # interval is the one of those three pairs (pooling seeds as more buildings would resample six).
    pooled = paired(np.array([0.6, 0.6, 0.6]), np.array([0.7, 0.75, 0.5]))
    for masks in ("label", "network"):
        result = compare(mean_report([reports(twin)[masks] for twin, _ in pairs]),
                         mean_report([reports(mix)[masks] for _, mix in pairs]), "start")
        assert result["buildings"] == 3
        assert result["f_0.02"]["b_minus_a"] == pytest.approx((0.1 + 0.15 - 0.1) / 3)
        assert result["f_0.02"]["interval_95"] == pytest.approx(pooled["interval_95"])
        assert ("mask_iou" in result) == (masks == "network")
    rows = mean_generated([generated(run) for _, run in pairs])
    assert [row["roof"] for row in rows] == ["flat", "shed", "shed"]
    assert rows[1]["b"]["f_0.02"] - rows[1]["a"]["f_0.02"] == pytest.approx(0.15)
    finished = run_pool_seeds("--pair", *pairs[0], "--pair", *pairs[1])
    assert finished.returncode == 0, finished.stderr
    assert "| shed | " in finished.stdout


def test_reports_that_do_not_pair_are_one_line_naming_them(tmp_path):
    write_run(tmp_path / "base", {"a": 0.5})
    missing = run_pool_seeds("--pair", tmp_path / "base", tmp_path / "mix")
    assert missing.returncode != 0
    assert "mix/roof_tables/metrics_label.json is missing: score the run first" in missing.stderr.splitlines()[-1]
    pairs = []
    for seed, names in enumerate((("a", "b"), ("a", "c"))):
        run = tmp_path / f"mix{seed}"
        write_generated(run, dict.fromkeys(names, 0.5), dict.fromkeys(names, 0.6), dict.fromkeys(names, "flat"))
        pairs.append((tmp_path / "base", run))
    with pytest.raises(EngineError, match="score different buildings"):
        mean_generated([generated(run) for _, run in pairs])
    # A report that names its checkpoints must name the pair's.
    write_run(tmp_path / "mix0", {"a": 0.6})
    report = json.loads((tmp_path / "mix0" / "synthetic_roofs.json").read_text())
    report["roofnets"] = {"twin": str(tmp_path / "other" / "roofnet.pt"), "mix": str(tmp_path / "mix0" / "roofnet.pt")}
    (tmp_path / "mix0" / "synthetic_roofs.json").write_text(json.dumps(report))
    mismatched = run_pool_seeds("--pair", *pairs[0])
    assert mismatched.returncode != 0
    assert re.search("other/roofnet.pt as twin, not .*base/roofnet.pt: pair each mix", mismatched.stderr)


def test_worse_beyond_noise_is_the_whole_interval_on_the_worse_side():
    """The promote rule: an F-score whose interval lies below 0, or a distance whose interval lies above it."""
    names = [f"b{i}" for i in range(40)]
    rng = np.random.default_rng(0)
    base = rng.uniform(0.8, 0.9, len(names))

    def report(shift_f, shift_cd):
        return {"per_building": [{"name": name, "start": {"f_0.001": f + shift_f, "f_0.02": f, "cd": 1e-3 + shift_cd}}
                                 for name, f in zip(names, base)]}

    assert worse_beyond_noise(compare(report(0, 0), report(0, 0), "start")) == []
    assert worse_beyond_noise(compare(report(0, 0), report(-0.01, 0), "start")) == ["f_0.001"]
    assert worse_beyond_noise(compare(report(0, 0), report(0.01, 1e-4), "start")) == ["cd"]


@pytest.mark.slow
def test_the_real_crops_row_runs_on_a_few_houses(tmp_path):
    """bench.results.real_crops on two houses of each held-out source (and every realworld house): each source
    has its row per way, each house its IoU, and the reading beats the no-look disc on the centred crops."""
    from bench.results.real_crops import WAYS

    if not (REPO.parent / "shared" / "realworld-train" / "index.csv").is_file():
        pytest.skip("../shared/realworld-train is not beside this checkout")
    done = subprocess.run([sys.executable, "-m", "bench.results.real_crops", "--limit", "2", "--out", tmp_path],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "real_crops.json").read_text())
    held_out = ("spacenet1-rio-wv2", "whu-aerial-christchurch", "oam-kampala-drone")
    assert [row["source"] for row in report["per_house"]].count(held_out[0]) == 2
    assert set(held_out) | {"all"} <= set(report["tables"])
    for way in WAYS:
        assert all(0.0 <= row[way] <= 1.0 for row in report["per_house"])
        assert report["tables"]["all"][way]["reading"]["count"] == len(report["per_house"])
    centred = report["tables"]["all"][WAYS[1]]
    assert centred["reading"]["mean_iou"] > centred["baseline"]["mean_iou"]
    assert "| all | centred, no GSD |" in done.stdout
