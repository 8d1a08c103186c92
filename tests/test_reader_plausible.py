"""The image reader never worse than the default (#38 item 6): a reading that the block contradicts (a shadow
running into a street canyon or a neighbour, a height the footprint's size makes implausible) falls back to the
default with the reason; the learned correction applies only inside its training range, its members' spread in
the sigma."""
import json
import math

import cv2
import numpy as np
import pytest

from helpers import REPO
from engine.heights.rule import ImageReading, building_heights, roof_half_span
from engine.heights.shadows import Sun, read_shadow

GSD = 0.25
CANYON_EAVE_M = 9.0


def canyon_block():
    """Three east-west rows of terraced houses (8 m frontages, 10 m deep, flat roofs at ``CANYON_EAVE_M``) with
    5 m streets between them, every street dark: under a sun from the south at 35 degrees each row's shadow
    (12.9 m) spans the street north of it, and north of the block lies the first row's shadow; the rest is lit
    ground. Returns the image, the footprints' masks."""
    height, width = int(60 / GSD), int(56 / GSD)
    rgb = np.full((height, width, 3), 170.0)
    rows_m = [(8, 18), (23, 33), (38, 48)]
    west, east = int(4 / GSD), int(52 / GSD)
    for (_, south_edge), (north_edge, _) in zip(rows_m, rows_m[1:]):
        rgb[int(south_edge / GSD):int(north_edge / GSD), west:east] = 45.0  # a street in shade
    rgb[:int(rows_m[0][0] / GSD), west:east] = 45.0  # the first row's own shadow, north of it
    masks = []
    for top, bottom in rows_m:
        for left in range(4, 52, 8):
            mask = np.zeros((height, width), bool)
            mask[int(top / GSD):int(bottom / GSD), int(left / GSD):int((left + 8) / GSD)] = True
            rgb[mask] = (120 + 9 * (len(masks) % 5), 70 + 5 * (len(masks) % 3), 60)  # roofs of several colours
            masks.append(mask)
    noise = np.random.default_rng(0).normal(0.0, 4.0, rgb.shape)
    return np.clip(rgb + noise, 0, 255).astype(np.uint8), masks


@pytest.mark.parametrize("azimuth, elevation", [(150.0, 55.0), (120.0, 55.0), (180.0, 55.0), (210.0, 40.0)])
def test_a_block_read_under_a_wrong_sun_with_street_canyon_shadows_is_no_worse_than_the_default(azimuth, elevation):
    """The sun is plausible but not the image's; every street is dark. The reader committed before this test
    read the canyons as shadows under 150/55 and 120/55 (top RMSE 1.18 and 2.98 m against the default's 0.69)."""
    rgb, masks = canyon_block()
    block = np.any(masks, axis=0)
    image_errors, default_errors = [], []
    for mask in masks:
        half_span = roof_half_span(mask, GSD)
        reading = read_shadow(rgb, mask, GSD, Sun(azimuth, elevation), others=block & ~mask)
        decided, default = building_heights(half_span, image=reading), building_heights(half_span)
        if decided.source == "default":
            assert decided.reason  # the record says why the image did not decide
        image_errors.append(decided.ridge - CANYON_EAVE_M)
        default_errors.append(default.ridge - CANYON_EAVE_M)
    assert math.sqrt(np.mean(np.square(image_errors))) <= math.sqrt(np.mean(np.square(default_errors))) + 1e-9


def lone_building(side_m: float, shadow_m: float):
    """A square flat-roofed building on lit ground at 0.25 m per pixel, its shadow ``shadow_m`` long to the
    north (a sun from the south)."""
    size = int(40 / GSD)
    rgb = np.full((size, size, 3), 170.0)
    mask = np.zeros((size, size), bool)
    top, left, side = int(20 / GSD), int(12 / GSD), int(side_m / GSD)
    mask[top:top + side, left:left + side] = True
    rgb[top - int(round(shadow_m / GSD)):top, left:left + side] = 45.0
    rgb[mask] = (150, 90, 70)
    noise = np.random.default_rng(1).normal(0.0, 3.0, rgb.shape)
    return np.clip(rgb + noise, 0, 255).astype(np.uint8), mask


def test_walls_lower_than_a_person_on_a_house_sized_footprint_fall_back_with_the_reason_a_sheds_are_read():
    sun = Sun(180.0, 45.0)  # shadows as long as the heights
    rgb, mask = lone_building(12.0, 1.0)  # 144 m², a 1 m shadow: 1 m walls
    reading = read_shadow(rgb, mask, GSD, sun)
    assert reading.eave is None and "implausible for a footprint of 144 m²" in reading.reason
    decided = building_heights(roof_half_span(mask, GSD), image=reading)
    assert decided.source == "default" and "implausible" in decided.reason
    rgb, mask = lone_building(4.0, 1.5)  # a 16 m² shed of 1.5 m
    reading = read_shadow(rgb, mask, GSD, sun)
    assert reading.reason is None and reading.eave == pytest.approx(1.5, abs=0.5)
    rgb, mask = lone_building(12.0, 6.0)  # the house with 6 m walls is read
    reading = read_shadow(rgb, mask, GSD, sun)
    assert reading.reason is None and reading.eave == pytest.approx(6.0, abs=0.6)
    assert reading.eave_sigma >= GSD  # at least the pixel a shadow's end is placed to, in metres at 45 degrees


FIXTURE = REPO / "tests" / "data" / "shadow_block"


def test_the_learned_correction_applies_inside_its_training_range_only_and_its_spread_widens_the_sigma():
    from engine.heights.correction import HeightCorrection
    from engine.nets.checkpoints import load_roofnet

    correction, roofnet = HeightCorrection(), load_roofnet()
    assert correction.within_training(correction.mean)
    assert not correction.within_training(correction.mean + 5.0 * correction.scale)
    name = "syn44_000002"  # a generated flat roof, as the correction was trained on
    truth = json.loads((FIXTURE / "truth.json").read_text())[name]
    rgb = cv2.cvtColor(cv2.imread(str(FIXTURE / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
    mask = cv2.imread(str(FIXTURE / f"{name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    sun = Sun(137.0, 35.0)
    reading = read_shadow(rgb, mask, truth["gsd_m"], sun)
    corrected = correction.apply(reading, rgb, mask, truth["gsd_m"], sun, roofnet)
    assert corrected.corrected
    assert corrected.eave_sigma > reading.eave_sigma and corrected.top_sigma > reading.top_sigma
    # a reading no generated building gives (walls of 200 m): outside the range, left as read
    towering = ImageReading(200.0, 205.0, 1.0, 2.0, reading.rays, None, reading.top_cue, reading.slope_deg, "shadow")
    assert correction.apply(towering, rgb, mask, truth["gsd_m"], sun, roofnet) == towering
