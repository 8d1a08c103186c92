"""bench/pool_seeds.py: the figures of several seeds averaged per building before the mixes are paired with
their twins, on real report files laid out as bench/roofnet_synthetic_mix.sh writes them."""
import json
import sys

import numpy as np
import pytest

from helpers import REPO

sys.path.insert(0, str(REPO / "bench"))
import pool_seeds  # noqa: E402
from compare_reports import paired  # noqa: E402

pytestmark = pytest.mark.bench

METRICS = ("f_0.001", "cd", "f_0.02")
GENERATED_METRICS = ("mask_iou", "height_mae_m", *METRICS)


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
        result = pool_seeds.pooled_val(pairs, masks)
        assert result["buildings"] == 3
        assert result["f_0.02"]["b_minus_a"] == pytest.approx((0.1 + 0.15 - 0.1) / 3)
        assert result["f_0.02"]["interval_95"] == pytest.approx(pooled["interval_95"])
        assert ("mask_iou" in result) == (masks == "network")
    rows = pool_seeds.pooled_generated(pairs)
    assert [row["roof"] for row in rows] == ["flat", "shed", "shed"]
    assert rows[1]["b"]["f_0.02"] - rows[1]["a"]["f_0.02"] == pytest.approx(0.15)
    assert pool_seeds.main(["--pair", str(pairs[0][0]), str(pairs[0][1]), "--pair", str(pairs[1][0]),
                            str(pairs[1][1])]) == 0
    assert "| shed | " in capsys.readouterr().out


def test_reports_that_do_not_pair_are_one_line_naming_them(tmp_path):
    write_run(tmp_path / "base", {"a": 0.5})
    with pytest.raises(SystemExit, match=r"mix/roof_tables/metrics_label.json is missing: score the run first"):
        pool_seeds.main(["--pair", str(tmp_path / "base"), str(tmp_path / "mix")])
    pairs = []
    for seed, names in enumerate((("a", "b"), ("a", "c"))):
        run = tmp_path / f"mix{seed}"
        write_generated(run, dict.fromkeys(names, 0.5), dict.fromkeys(names, 0.6), dict.fromkeys(names, "flat"))
        pairs.append((tmp_path / "base", run))
    with pytest.raises(SystemExit, match="score different buildings"):
        pool_seeds.pooled_generated(pairs)
    # A report that names its checkpoints must name the pair's.
    report = json.loads((tmp_path / "mix0" / "synthetic_roofs.json").read_text())
    report["roofnets"] = {"twin": str(tmp_path / "other" / "roofnet.pt"), "mix": str(tmp_path / "mix0" / "roofnet.pt")}
    (tmp_path / "mix0" / "synthetic_roofs.json").write_text(json.dumps(report))
    with pytest.raises(SystemExit, match="other/roofnet.pt as twin, not .*base/roofnet.pt: pair each mix"):
        pool_seeds.pooled_generated(pairs[:1])
