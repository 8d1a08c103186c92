"""Copy a generator run's views, outlines and truth into a test fixture (tests/data/*/make.sh).

    python3 tests/data/copy_fixture.py SOURCE TARGET OUTLINE [KEY ...]

OUTLINE: the generator part whose PNGs go beside the views, ``masks`` (as NAME_mask.png) or ``footprints``
(NAME_footprint.png). ``truth.json`` holds each building's roof, GSD, sun and the extra meta KEYs, with its
eave and top from ``levels``.
"""
import json
import pathlib
import shutil
import sys

source, target = map(pathlib.Path, sys.argv[1:3])
outline, extra = sys.argv[3], sys.argv[4:]
suffix = {"masks": "mask", "footprints": "footprint"}[outline]
truth = {}
for meta in sorted(source.glob("meta/*.json")):
    m = json.loads(meta.read_text())
    name = m["name"]
    shutil.copy(source / "dt_roof_image" / f"{name}.jpg", target / f"{name}.jpg")
    shutil.copy(source / outline / f"{name}.png", target / f"{name}_{suffix}.png")
    truth[name] = {key: m[key] for key in ("roof", "gsd_m", "sun_azimuth_deg", "sun_elevation_deg", *extra)}
    truth[name].update(eave_m=m["levels"]["eave_m"], top_m=m["levels"]["top_m"])
(target / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
