"""The roof's rise read from its shading (engine.heights.rise), on the Blender generator's buildings of
``tests/data/shadow_block`` (one sun: azimuth 137, elevation 35 degrees), with the bundled roof network."""
import numpy as np
import pytest

from engine.heights.shadows import Sun
from engine.heights.rise import read_roof_rise
from engine.nets.checkpoints import load_roofnet
from test_shadows import SUN, TRUTH, building

PITCHED = ("syn44_000000", "syn44_000003", "syn44_000004")  # a gable (rise 2.82 m) and two hips (1.14, 3.76 m)
FLAT = ("syn44_000002", "syn44_000005", "syn44_000009")
ROOFNET = load_roofnet()  # the shipped roof network, read once for the module


def rise(rgb, mask, gsd, sun):
    return read_roof_rise(rgb, mask, gsd, sun, ROOFNET)


@pytest.mark.parametrize("name", PITCHED)
def test_a_pitched_roofs_rise_is_read_from_its_faces_shading_within_a_quarter(name):
    rgb, mask = building(name)
    truth = TRUTH[name]
    reading = rise(rgb, mask, truth["gsd_m"], SUN)
    assert reading.reason is None and 5.0 < reading.pitch_deg < 50.0
    assert reading.rise_m == pytest.approx(truth["top_m"] - truth["eave_m"], rel=0.25)


@pytest.mark.parametrize("name", FLAT)
def test_a_flat_roof_reads_as_flat(name):
    rgb, mask = building(name)
    reading = rise(rgb, mask, TRUTH[name]["gsd_m"], SUN)
    assert reading.reason is None and reading.pitch_deg <= 5.0 and reading.rise_m < 0.5


def test_the_reading_follows_the_sun_in_the_image_frame():
    """The building and its sun turned a quarter (image up to the left, the sun's azimuth 90 degrees less) read
    alike; the same roof under the sun from the opposite side does not (its lit faces are then the wrong ones)."""
    name = "syn44_000004"
    rgb, mask = building(name)
    gsd = TRUTH[name]["gsd_m"]
    reading = rise(rgb, mask, gsd, SUN)
    turned = rise(np.ascontiguousarray(np.rot90(rgb)), np.ascontiguousarray(np.rot90(mask)), gsd,
                            Sun(SUN.azimuth_deg - 90.0, SUN.elevation_deg))
    assert turned.pitch_deg == pytest.approx(reading.pitch_deg, abs=2.0)
    assert turned.rise_m == pytest.approx(reading.rise_m, rel=0.1)
    opposite = rise(rgb, mask, gsd, Sun(SUN.azimuth_deg + 180.0, SUN.elevation_deg))
    assert abs(opposite.pitch_deg - reading.pitch_deg) > 10.0


def test_a_roof_of_one_brightness_shows_no_pitch_and_an_empty_footprint_says_why():
    name = "syn44_000000"
    rgb, mask = building(name)
    painted = rgb.copy()
    painted[mask] = rgb[mask].mean(axis=0).astype(np.uint8)  # a shed, or a flat roof: one plane, one brightness
    assert rise(painted, mask, TRUTH[name]["gsd_m"], SUN).pitch_deg == 0.0
    empty = rise(rgb, np.zeros_like(mask), TRUTH[name]["gsd_m"], SUN)
    assert empty.rise_m is None and "covers 0 pixels" in empty.reason


def test_a_grey_or_16_bit_crop_is_read_like_its_rgb_and_a_tiny_or_blank_roof_says_why():
    from test_shadows import shadow_on_a_neighbour

    name = "syn44_000004"
    rgb, mask = building(name)
    gsd = TRUTH[name]["gsd_m"]
    # 16-bit: stretched to 8-bit as image files are (2nd to 98th percentile), which bends the faces' brightness
    # ratios, so only read, not compared (docs/city-blocks.md says so)
    assert rise(rgb.astype(np.uint16) * 257, mask, gsd, SUN).reason is None
    grey = rise(rgb.mean(axis=2).astype(np.uint8), mask, gsd, SUN)
    assert grey.reason is None and 5.0 < grey.pitch_deg < 50.0
    tiny = np.zeros_like(mask)
    tiny[mask.shape[0] // 2, mask.shape[1] // 2] = True
    assert "fewer than the" in rise(rgb, tiny, gsd, SUN).reason
    drawn, house, _ = shadow_on_a_neighbour()  # one flat colour: the network sees no faces
    blank = rise(drawn, house, 0.2, Sun(180.0, 45.0))
    assert blank.rise_m is None and "fewer than two roof faces" in blank.reason


def test_the_leaning_roof_is_the_footprint_moved_east_and_north():
    from engine.heights.lean import leaning_roof

    footprint = np.zeros((40, 40), bool)
    footprint[10:20, 10:20] = True
    moved = leaning_roof(footprint, (2.0, 1.0), 0.5)  # 4 pixels east (columns), 2 north (up the rows)
    rows, cols = np.nonzero(moved)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (8, 17, 14, 23)
