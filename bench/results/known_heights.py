"""Heights from what the block knows, against the LiDAR truth of the real sets (``../shared/realworld``).

    python -m bench.results.known_heights [--sets ../shared/realworld/ign_bresse ../shared/realworld/ign_montpellier]
        [--json OUT.json]

Per set (its ``buildings.json``: ``roof_height_p95_m`` the top, ``eave_height_proxy_m`` the eave), what ``batch``
gives each building's heights (its planning, the block's cues and knowledge, each building's reading:
``engine.batch``; not the networks, which the heights do not depend on), per rule:

- ``fixed default``: nothing given, two storeys and a 30 degree roof for every footprint (the rule before the
  default read the footprint);
- ``footprint default``: nothing given, the default as the footprint reads it (``engine.heights.rule
  .footprint_default``: a shed, an annex is one storey);
- ``neighbours, k known``: k buildings' LiDAR eave and top given (as ``--known-heights`` gives them), over every
  choice of k of the set's buildings, the others' heights from them (``engine.heights.neighbours``); the
  RMSE is over every choice and every other building;
- ``image, sun from k known`` (k at least ``engine.heights.calibrate.MIN_CALIBRATING``): the same, the image
  read under the sun the known buildings' shadows calibrate (the azimuth solved from the shadows, no
  elevation given; the learned correction off, as it needs the roof network's reading), where their shadows
  agree on one; how many choices calibrated a sun, and its elevation, are printed.

A footprint the image's edge cuts is scored as ``batch`` reads it (its part inside), as the issue's hidden
town is. The truth is the LiDAR's; these few buildings are a check, not a tuning set.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
from pathlib import Path

from bench.results.real_heights import SETS, real_sets



def block(folder: Path) -> dict:
    """The set's orthophoto, footprints (by their ``name``) and truth."""
    from engine.geo.footprints import read_footprints
    from engine.geo.orthophoto import read_orthophoto

    photo = read_orthophoto(folder / "image.tif")
    found = read_footprints(folder / "footprints.geojson", photo.crs, "name")
    truth = {b["name"]: b for b in json.loads((folder / "buildings.json").read_text())["buildings"]
             if b.get("height_valid")}
    return {"name": folder.name, "photo": photo, "found": found, "truth": truth}


def block_heights(data: dict, settings, known: dict) -> tuple[dict, object]:
    """What batch gives each building (by id), and the block's cues, with ``known`` (id -> (eave, top))."""
    from engine.batch.cues import block_cues, block_knowledge, building_heights_read
    from engine.batch.plan import Footprints, cut
    from engine.batch.run import plan_block

    photo, found = data["photo"], data["found"]
    around = Footprints(found)
    cues = block_cues(photo, found, settings, around)
    plans, _, _ = plan_block(found, photo, settings, cues, around, {})
    informed = block_knowledge(cues, plans, photo, found, settings, known, around)
    if informed.sun != cues.sun:
        plans, _, _ = plan_block(found, photo, settings, informed, around, {})
    return {plan.id: building_heights_read(plan, cut(plan, photo), photo.gsd, settings, informed)
            for plan in plans}, informed


def fixed_default(data: dict) -> dict:
    """Each building's heights by the rule with nothing given and no fallback (two storeys for all)."""
    from engine.batch.plan import BuildingPlan, crop_mask, plan_building
    from engine.heights.rule import building_heights, roof_half_span
    from engine.settings import BatchSettings

    photo, heights = data["photo"], {}
    for index, footprint in enumerate(data["found"]):
        plan = plan_building(footprint, index, photo, BatchSettings(heights="default"))
        if isinstance(plan, BuildingPlan):
            heights[plan.id] = building_heights(roof_half_span(crop_mask(plan.polygon, photo, plan.crop), photo.gsd))
    return heights


def errors(heights: dict, truth: dict, others) -> list:
    """(top error, eave error, source) of each of ``others`` with truth that was built."""
    return [(heights[name].ridge - truth[name]["roof_height_p95_m"], heights[name].eave -
             truth[name]["eave_height_proxy_m"], heights[name].source) for name in others if name in heights]


def rmse(values) -> float:
    values = list(values)
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else float("nan")


def set_rows(data: dict) -> list[dict]:
    from engine.heights.calibrate import MIN_CALIBRATING
    from engine.settings import BatchSettings

    truth, names = data["truth"], sorted(data["truth"])
    rows = []

    def row(rule, k, found, choices=None, suns=None):
        rows.append({"set": data["name"], "rule": rule, "k": k, "scored": len(found),
                     "top_rmse": rmse(e[0] for e in found), "eave_rmse": rmse(e[1] for e in found),
                     "sources": sorted({e[2] for e in found}), "choices": choices, "suns": suns})

    row("fixed default", 0, errors(fixed_default(data), truth, names))
    row("footprint default", 0, errors(block_heights(data, BatchSettings(heights="default"), {})[0], truth, names))
    for k in range(1, len(names)):
        neighbours, image, suns = [], [], []
        choices = list(itertools.combinations(names, k))
        for chosen in choices:
            known = {name: (truth[name]["eave_height_proxy_m"], truth[name]["roof_height_p95_m"]) for name in chosen}
            others = [name for name in names if name not in chosen]
            neighbours += errors(block_heights(data, BatchSettings(heights="default"), known)[0], truth, others)
            if k >= MIN_CALIBRATING:
                heights, cues = block_heights(data, BatchSettings(height_correction="none"), known)
                if cues.sun is not None:
                    suns.append((round(cues.sun.azimuth_deg, 1), round(cues.sun.elevation_deg, 1)))
                image += errors(heights, truth, others)
        row("neighbours", k, neighbours, len(choices))
        if k >= MIN_CALIBRATING:
            row("image, sun from k known", k, image, len(choices), suns)
    return rows


def print_rows(rows: list[dict]) -> None:
    print("| set | rule | k known | choices | others scored | top RMSE m | eave RMSE m | sources | suns calibrated "
          "(azimuth, elevation) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for item in rows:
        suns = "-" if item["suns"] is None else f"{len(item['suns'])}: {item['suns']}"
        print(f"| {item['set']} | {item['rule']} | {item['k']} | {item['choices'] or 1} | {item['scored']} | "
              f"{item['top_rmse']:.2f} | {item['eave_rmse']:.2f} | {', '.join(item['sources'])} | {suns} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SETS))
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args(argv)
    folders = real_sets(args.sets)
    rows = [item for folder in folders for item in set_rows(block(folder))]
    print_rows(rows)
    if args.json:
        from engine.core.files import atomic_path

        with atomic_path(args.json) as temporary:
            temporary.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
