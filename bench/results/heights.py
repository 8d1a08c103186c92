"""Heights from the image against the truth: the shadow reader (engine.heights.shadows) and the default rule.

    python -m aim2pc_addon.datagen --count 320 --seed 42 --workers 1 --points 200 --samples 8 --whole-shadow \\
        --out data/heights_test                                   # the generated set (crops hold whole shadows)
    python -m bench.results.heights --generated data/heights_test [--limit N] [--block tests/data/shadow_block] \\
        [--bresse ../shared/realworld/ign_bresse] [--speed] [--json OUT.json]
    (with --block, --speed times the reader in batch's preparation)

``--generated``: a generator folder (``meta/NAME.json`` holds the eave and top in metres, the GSD and the
sun). Each building's view and mask are read with its true sun; printed per roof type and GSD band, eave and
top RMSE and bias (metres) of:

- ``default``: the rule's default (2 storeys, 30 degree roof capped at 5 m rise), every building;
- ``image rule``: the reader where it saw a shadow, else the default (what ``reconstruct`` does, which knows
  the one building);
- ``shadow``: the reader alone on the buildings where it saw one (``read`` of them), its eave and its top
  (eave plus the default rise clipped to what the shadow allows, or the shadow's own slope);
- ``shadow top``: only the buildings whose shadow fixed the roof's slope (``top_cue`` "shadow").
- ``rule, others known`` and ``shadow, others known``: the same with the neighbours' footprints given
  (``neighbour_footprints``), as ``batch --sun-elevation`` reads each building with the block's other
  footprints: a shadow that runs into a neighbour's lit roof is read on its other rays.
- ``rule, corrected``: that rule with the shadow's reading moved by the learned correction
  (``engine.heights.correction``, which takes the roof's shading among its inputs), the shading read by the
  roof network on a square framed around the footprint (as the correction was trained);
- ``rule, corrected, batch``: the same with the shading read from the roof network's one reading that
  ``batch`` makes for the reconstruction (the footprint's bounds and margin, letterboxed).

Then the roof's rise (top less eave) on its own: the default rule's and the one its shading shows
(``engine.heights.rise``, the roof network telling the faces, the true sun).

Then the zoom check: each view at most 0.125 m/px read again at twice and four times its pixel size.

``--block``: ten buildings under one sun (``tests/data/shadow_block``): the azimuth solved from all of
them, its error. ``--bresse``: the real houses of ``ign_bresse`` (LiDAR truth): the azimuth solved from the
orthophoto; the image's acquisition time is not in its metadata, so no elevation is known and the heights
stay the default's (printed against the LiDAR), and the shadow length each house shows is printed with the
sun elevation that its LiDAR eave would imply (a consistency check, not an estimate).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

GSD_BANDS = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.5))


def read_building(folder: Path, meta: dict):
    name = meta["name"]
    rgb = cv2.cvtColor(cv2.imread(str(folder / "dt_roof_image" / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
    return rgb, cv2.imread(str(folder / "masks" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 127


def neighbour_footprints(meta: dict, shape) -> np.ndarray:
    """The footprints of a generated view's neighbours (``meta["neighbours"]``: boxes in metres, x east and y
    north, with their heights) at the view's pixels: what ``batch`` knows of the buildings around each one."""
    crop, gsd = meta["crop"], meta["gsd_m"]
    found = np.zeros(shape, np.uint8)
    for x0, y0, x1, y1, *_ in meta["neighbours"]:
        corners = [(x0 - crop["left"]) / gsd, (crop["top"] - y1) / gsd, (x1 - crop["left"]) / gsd,
                   (crop["top"] - y0) / gsd]
        c0, r0, c1, r1 = (int(round(value)) for value in corners)
        cv2.rectangle(found, (c0, r0), (c1 - 1, r1 - 1), 1, -1)
    return found.astype(bool)


def batch_roof_fields(rgb, mask, gsd: float, roofnet):
    """The roof network's reading of a building as ``batch`` makes it once for its reconstruction (the
    footprint's bounds and batch's margin, letterboxed, the footprint given), as the shading read's fields."""
    from engine.core.imaging import letterbox_image, letterbox_mask
    from engine.heights.rise import fields_from_reading
    from engine.roof.reading import read_roofs
    from engine.settings import MARGIN_SHARE

    rows, cols = np.nonzero(mask)
    margin = MARGIN_SHARE * max(np.ptp(rows) + 1, np.ptp(cols) + 1)
    row0, col0 = max(int(math.floor(rows.min() - margin)), 0), max(int(math.floor(cols.min() - margin)), 0)
    row1 = min(int(math.ceil(rows.max() + 1 + margin)), mask.shape[0])
    col1 = min(int(math.ceil(cols.max() + 1 + margin)), mask.shape[1])
    crop, crop_mask = rgb[row0:row1, col0:col1], mask[row0:row1, col0:col1]
    square, letterbox = letterbox_image(crop)
    (reading,) = read_roofs(roofnet, [square], [letterbox_mask(crop_mask)])
    return fields_from_reading(crop, reading, letterbox, gsd)


def generated_rows(folder: Path, limit: int | None = None) -> list[dict]:
    from engine.heights.correction import HeightCorrection
    from engine.heights.rule import building_heights, roof_half_span
    from engine.heights.shadows import Sun, read_shadow
    from engine.heights.rise import read_roof_rise
    from engine.nets.checkpoints import load_roofnet

    correction, roofnet = HeightCorrection(), load_roofnet()
    rows = []
    metas = sorted(folder.glob("meta/*.json"))[:limit]
    started = time.monotonic()
    for path in metas:
        meta = json.loads(path.read_text())
        rgb, mask = read_building(folder, meta)
        gsd = meta["gsd_m"]
        default = building_heights(roof_half_span(mask, gsd))
        sun = Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"])
        reading = read_shadow(rgb, mask, gsd, sun)
        beside = read_shadow(rgb, mask, gsd, sun, others=neighbour_footprints(meta, mask.shape))
        rule = building_heights(roof_half_span(mask, gsd), image=reading)
        rule_beside = building_heights(roof_half_span(mask, gsd), image=beside)
        learned = building_heights(roof_half_span(mask, gsd),
                                   image=correction.apply(beside, rgb, mask, gsd, sun, roofnet))
        once = building_heights(roof_half_span(mask, gsd), image=correction.apply(
            beside, rgb, mask, gsd, sun, roof_fields=batch_roof_fields(rgb, mask, gsd, roofnet)))
        rows.append({"name": meta["name"], "roof": meta["roof"], "gsd": gsd, "elevation": meta["sun_elevation_deg"],
                     "eave": meta["levels"]["eave_m"], "top": meta["levels"]["top_m"],
                     "default": (default.eave, default.ridge), "rule": (rule.eave, rule.ridge),
                     "shadow": (reading.eave, reading.top) if reading.reason is None else None,
                     "top_cue": reading.top_cue, "reason": reading.reason,
                     "rule_beside": (rule_beside.eave, rule_beside.ridge),
                     "shadow_beside": (beside.eave, beside.top) if beside.reason is None else None,
                     "rule_learned": (learned.eave, learned.ridge), "rule_learned_once": (once.eave, once.ridge),
                     "rises": {"default": default.ridge - default.eave,
                               "shading": read_roof_rise(rgb, mask, gsd, sun, roofnet).rise_m}})
    print(f"{len(rows)} buildings read in {time.monotonic() - started:.1f} s")
    return rows


def errors(rows, key, part):
    index = {"eave": 0, "top": 1}[part]
    return np.array([row[key][index] - row[part] for row in rows if row[key] is not None])


def summary(rows, key) -> str:
    eave, top = errors(rows, key, "eave"), errors(rows, key, "top")
    if not len(eave):
        return "   -"
    return (f"{len(eave):4d}  eave {math.sqrt((eave ** 2).mean()):5.2f} {eave.mean():+5.2f} "
            f"(med |e| {np.median(np.abs(eave)):4.2f})  top {math.sqrt((top ** 2).mean()):5.2f} {top.mean():+5.2f} "
            f"(med |e| {np.median(np.abs(top)):4.2f})")


def print_generated(rows: list[dict]) -> dict:
    groups = {"all": rows}
    for roof in sorted({row["roof"] for row in rows}):
        groups[roof] = [row for row in rows if row["roof"] == roof]
    for low, high in GSD_BANDS:
        groups[f"GSD {low:g}-{high:g}"] = [row for row in rows if low <= row["gsd"] < high or
                                           high == GSD_BANDS[-1][1] and row["gsd"] == high]
    print("group              rule                  n     eave RMSE bias (m)             top RMSE bias (m)")
    report = {}
    for group, members in groups.items():
        shadow_top = [dict(row, shadow_top=row["shadow"]) for row in members if row["top_cue"] == "shadow"]
        for label, key, chosen in (("default", "default", members), ("image rule", "rule", members),
                                   ("shadow", "shadow", members), ("shadow top", "shadow_top", shadow_top),
                                   ("rule, others known", "rule_beside", members),
                                   ("shadow, others known", "shadow_beside", members),
                                   ("rule, corrected", "rule_learned", members),
                                   ("rule, corrected, batch", "rule_learned_once", members)):
            line = summary(chosen, key)
            print(f"{group:18s} {label:20s} {line}")
            report.setdefault(group, {})[label] = line.strip()
    print("group              roof's rise (top less eave) RMSE, median |e| (m): the default rule's, the shading's")
    for group, members in groups.items():
        parts = []
        for cue in ("default", "shading"):
            error = np.array([row["rises"][cue] - (row["top"] - row["eave"]) for row in members
                              if row["rises"][cue] is not None])
            parts.append(f"{cue} {len(error):4d} {math.sqrt((error ** 2).mean()):5.2f} {np.median(np.abs(error)):5.2f}"
                         if len(error) else f"{cue}    -")
        print(f"{group:18s} " + "   ".join(parts))
        report[group]["rise"] = "   ".join(parts)
    reasons = {}
    for row in rows:
        if row["reason"]:
            why = row["reason"].split(" (")[0].split(":")[0]
            reasons[why] = reasons.get(why, 0) + 1
    print("no shadow read:", reasons)
    report["no shadow read"] = reasons
    return report


def zoom_check(folder: Path, finest: float = 0.125) -> dict:
    """The same building at three zooms: each generated view at most ``finest`` m/px read as it is and
    shrunk to twice and four times its pixel size (area averaging); the largest spread of the three eave and
    top readings over their mean, per building where all three read a shadow: as read, and moved by the
    learned correction (whose inputs are measured at 0.5 m per pixel, the roof's shading on the network's
    letterboxed square)."""
    from engine.heights.correction import HeightCorrection
    from engine.nets.checkpoints import load_roofnet
    from engine.heights.shadows import Sun, read_shadow

    correction, roofnet = HeightCorrection(), load_roofnet()
    spreads = {"read": [], "corrected": []}
    for path in sorted(folder.glob("meta/*.json")):
        meta = json.loads(path.read_text())
        if meta["gsd_m"] > finest:
            continue
        rgb, mask = read_building(folder, meta)
        sun = Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"])
        readings = {"read": [], "corrected": []}
        for factor in (1, 2, 4):
            size = (mask.shape[1] // factor, mask.shape[0] // factor)
            small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            small_mask = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
            gsd = meta["gsd_m"] * mask.shape[1] / size[0]
            reading = read_shadow(small, small_mask, gsd, sun)
            readings["read"].append(reading)
            readings["corrected"].append(correction.apply(reading, small, small_mask, gsd, sun, roofnet))
        for kind, found in readings.items():
            if all(reading.reason is None for reading in found):
                eaves, tops = (np.array([getattr(r, key) for r in found]) for key in ("eave", "top"))
                spreads[kind].append((np.ptp(eaves) / eaves.mean(), np.ptp(tops) / tops.mean()))
    report = {}
    for kind, found in spreads.items():
        found = np.array(found)
        within = (found.max(axis=1) <= 0.05).mean() if len(found) else float("nan")
        print(f"zoom check ({kind}): {len(found)} buildings at <= {finest} m/px read at 1x, 2x, 4x their pixel size: "
              f"eave spread median {np.median(found[:, 0]):.1%}, top {np.median(found[:, 1]):.1%}; all within 5 %: "
              f"{within:.0%}")
        report[kind] = {"buildings": len(found), "eave_spread_median": float(np.median(found[:, 0])),
                        "top_spread_median": float(np.median(found[:, 1])), "within_5_percent": float(within)}
    return report


def block_azimuth(folder: Path) -> dict:
    from engine.heights.shadows import solve_sun_azimuth

    truth = json.loads((folder / "truth.json").read_text())
    crops, masks = [], []
    for name in truth:
        crops.append(cv2.cvtColor(cv2.imread(str(folder / f"{name}.jpg")), cv2.COLOR_BGR2RGB))
        masks.append(cv2.imread(str(folder / f"{name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 127)
    started = time.monotonic()
    fit = solve_sun_azimuth(crops, masks, [truth[name]["gsd_m"] for name in truth])
    true = next(iter(truth.values()))["sun_azimuth_deg"]
    error = (fit.azimuth_deg - true + 180.0) % 360.0 - 180.0
    print(f"block of {fit.buildings}: azimuth solved {fit.azimuth_deg:.1f} deg, true {true:.1f}, error {error:+.1f} "
          f"(score {fit.score:.2f}, {time.monotonic() - started:.1f} s)")
    return {"solved": fit.azimuth_deg, "true": true, "error": error, "score": fit.score}


def bresse(folder: Path) -> dict:
    """ign_bresse through batch's own steps (``engine.batch.cues.batch_sun`` and its plan): the azimuth solved
    from the orthophoto; with no elevation known, the default heights against the LiDAR; and, as a check,
    each house's eave shadow read at an elevation of 45 degrees (where a height reads as its shadow's
    length) with the elevation that its LiDAR eave would imply."""
    from engine.batch.cues import BlockCues, batch_sun
    from engine.geo.footprints import read_footprints
    from engine.geo.orthophoto import read_orthophoto
    from engine.heights.correction import HeightCorrection
    from engine.nets.checkpoints import load_roofnet
    from engine.settings import BatchSettings

    photo = read_orthophoto(folder / "image.tif")
    truth = {entry["name"]: entry for entry in json.loads((folder / "buildings.json").read_text())["buildings"]}
    found = read_footprints(folder / "footprints.geojson", photo.crs, "name")
    unknown = BatchSettings()
    _, facts, reason = batch_sun(photo, found, unknown)
    sun, at_45, _ = batch_sun(photo, found, BatchSettings(sun_elevation=45.0))
    print(f"ign_bresse: azimuth solved from {at_45.get('azimuth_buildings')} houses: {at_45.get('azimuth_deg')} deg "
          f"(score {at_45.get('azimuth_score')}); no acquisition time in its metadata, so batch keeps the "
          f"default heights: {reason}")
    rows = []
    correction, roofnet = HeightCorrection(), load_roofnet()
    for index, footprint in enumerate(found):
        entry = truth[footprint.id]
        default = planned_heights(footprint, index, photo, unknown, BlockCues(image_reason=reason))
        shadow = planned_heights(footprint, index, photo, BatchSettings(sun_elevation=45.0), BlockCues(sun),
                                 correction, roofnet) if sun else None
        length = shadow.eave if shadow is not None and shadow.source == "image" else None
        implied = math.degrees(math.atan2(entry["eave_height_proxy_m"], length)) if length else None
        rows.append({"name": footprint.id, "lidar_top": entry["roof_height_p95_m"],
                     "lidar_eave": entry["eave_height_proxy_m"], "default_top": default.ridge,
                     "default_eave": default.eave, "source": default.source,
                     "shadow_length_m": length, "implied_elevation_deg": implied})
        print(f"  {footprint.id}: LiDAR top {entry['roof_height_p95_m']:5.2f} eave {entry['eave_height_proxy_m']:5.2f} | "
              f"{default.source} top {default.ridge:5.2f} eave {default.eave:5.2f} | eave "
              f"shadow {'-' if length is None else f'{length:5.2f} m'}, LiDAR eave implies elevation "
              f"{'-' if implied is None else f'{implied:4.1f} deg'}")
    top = np.array([row["default_top"] - row["lidar_top"] for row in rows])
    eave = np.array([row["default_eave"] - row["lidar_eave"] for row in rows])
    print(f"  default against LiDAR: top RMSE {math.sqrt((top ** 2).mean()):.2f} m, eave RMSE "
          f"{math.sqrt((eave ** 2).mean()):.2f} m")
    return {"sun": facts, "solved": at_45, "buildings": rows}


def planned_heights(footprint, index: int, photo, settings, cues, correction=None, roofnet=None):
    """A footprint's heights as batch reads them (``engine.batch.plan`` and ``cues``), without the network's
    reconstruction (the shading, where corrected, read by ``roofnet``); None where batch would not build it."""
    from engine.batch.cues import building_heights_read
    from engine.batch.plan import BuildingPlan, Footprints, cut, plan_building

    plan = plan_building(footprint, index, photo, settings, cues, Footprints([footprint]) if cues.sun else None)
    if not isinstance(plan, BuildingPlan):
        return None
    return building_heights_read(plan, cut(plan, photo), photo.gsd, settings, cues, correction, roofnet)


def compose_block(fixture: Path, folder: Path, gsd: float = 0.4, outline: str = "mask") -> tuple:
    """The fixture's buildings (tests/data/shadow_block, or lean_block with ``outline="footprint"``) side by
    side in one GeoTIFF at ``gsd`` (EPSG:2154) with their footprints (GeoJSON, from the outlines of their
    NAME_OUTLINE.png): a block under one sun (and one view) for ``batch``."""
    from engine.geo.orthophoto import write_geotiff

    truth = json.loads((fixture / "truth.json").read_text())
    tiles, features, column = [], [], 0
    for name in truth:
        rgb = cv2.cvtColor(cv2.imread(str(fixture / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
        mask = (cv2.imread(str(fixture / f"{name}_{outline}.png"), cv2.IMREAD_GRAYSCALE) > 127).astype(np.uint8)
        scale = truth[name]["gsd_m"] / gsd
        size = (round(mask.shape[1] * scale), round(mask.shape[0] * scale))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
        contour = max(cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0], key=cv2.contourArea)
        corners = contour[:, 0, :].astype(float) + 0.5 + [column, 0]  # pixel centres, edges at integers
        ring = [[870000.0 + c * gsd, 6600000.0 - r * gsd] for c, r in corners]
        features.append({"type": "Feature", "id": name, "properties": {},
                         "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]}})
        tiles.append(rgb)
        column += rgb.shape[1]
    height = max(tile.shape[0] for tile in tiles)
    image = np.concatenate([np.pad(tile, ((0, height - tile.shape[0]), (0, 0), (0, 0)), mode="edge")
                            for tile in tiles], axis=1)
    folder.mkdir(parents=True, exist_ok=True)
    write_geotiff(folder / "block.tif", image, (gsd, 0.0, 870000.0, 0.0, -gsd, 6600000.0), "EPSG:2154")
    (folder / "block.geojson").write_text(json.dumps({
        "type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::2154"}},
        "features": features}))
    return folder / "block.tif", folder / "block.geojson"


def reader_speed(fixture: Path, repeats: int = 5) -> dict:
    """What reading heights from the image adds to batch's preparation of a building (``engine.batch.plan``,
    before the network, whose time is the same either way), on the fixture composed into one orthophoto:
    with the default heights, and reading each shadow under the given sun; and solving the sun's azimuth."""
    import tempfile

    from engine.batch.cues import BlockCues, batch_sun
    from engine.geo.footprints import read_footprints
    from engine.geo.orthophoto import read_orthophoto
    from engine.settings import BatchSettings

    with tempfile.TemporaryDirectory() as folder:
        image, footprints = compose_block(fixture, Path(folder))
        photo = read_orthophoto(image)
        found = read_footprints(footprints, photo.crs, None)
    timings = {}
    for label, settings in (("default", BatchSettings(heights="default")),
                            ("image", BatchSettings(sun_azimuth=137.0, sun_elevation=35.0)),
                            ("solved", BatchSettings(sun_elevation=35.0))):
        started = time.monotonic()
        sun, _, reason = batch_sun(photo, found, settings)
        solved = time.monotonic() - started
        started = time.monotonic()
        for _ in range(repeats):
            for index, footprint in enumerate(found):
                planned_heights(footprint, index, photo, settings, BlockCues(sun, reason))
        timings[label] = {"sun_s": solved, "per_building_s": (time.monotonic() - started) / repeats / len(found)}
    extra = timings["image"]["per_building_s"] - timings["default"]["per_building_s"]
    print(f"{len(found)} buildings at 0.4 m/px, {repeats} times: preparing one takes "
          f"{timings['default']['per_building_s'] * 1000:.1f} ms with the default heights, "
          f"{timings['image']['per_building_s'] * 1000:.1f} ms reading its shadow (+{extra * 1000:.1f} ms); solving "
          f"the sun's azimuth from them, once per image: {timings['solved']['sun_s']:.2f} s")
    return timings


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--generated", type=Path, help="a generator folder with meta/, masks/, dt_roof_image/")
    parser.add_argument("--limit", type=int, help="the first N buildings of --generated")
    parser.add_argument("--block", type=Path, help="buildings under one sun (tests/data/shadow_block)")
    parser.add_argument("--bresse", type=Path, help="../shared/realworld/ign_bresse")
    parser.add_argument("--speed", action="store_true", help="with --block: time the reader in batch's preparation")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    report = {}
    if args.generated:
        report["generated"] = print_generated(generated_rows(args.generated, args.limit))
        report["zoom"] = zoom_check(args.generated)
    if args.block:
        report["block"] = block_azimuth(args.block)
    if args.bresse:
        report["bresse"] = bresse(args.bresse)
    if args.speed and args.block:
        report["speed"] = reader_speed(args.block)
    if args.json:
        from engine.core.files import atomic_path

        with atomic_path(args.json) as temporary:
            temporary.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
