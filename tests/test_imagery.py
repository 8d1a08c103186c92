"""The roof network on the imagery users bring: a degraded photo is still read, the scale is the ground's (not the
image's), an image with no building is refused, a given mask never is. With the shipped roof network
(engine/models/aim2pc/roofnet_default.pt) and real files; the figures are bench.robustness.imagery's."""
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO
from engine.core.imaging import read_image
from engine.core.masks import read_mask
from engine.data.realworld import synthetic_negatives
from engine.nets.checkpoints import load_roofnet
from engine.roof.reading import centre_buildings

# Another roof network for the segmentation tests below (a candidate, before step 8 ships it:
# bench/experiments/weight_average_gates.sh); the shipped one by default.
ROOF_CHECKPOINT = os.environ.get("AIM2PC_ROOF_CHECKPOINT")
CHECKPOINT_FLAG = ("--checkpoint", ROOF_CHECKPOINT) if ROOF_CHECKPOINT else ()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def zoomed_out(image: np.ndarray, factor: int) -> np.ndarray:
    """The photo ``factor`` times coarser in the middle of as many pixels as before: more ground around it
    (mirrored), the house ``factor`` times smaller in the frame."""
    height, width = image.shape[:2]
    small = cv2.resize(image, (width // factor, height // factor), interpolation=cv2.INTER_AREA)
    rows, cols = height - small.shape[0], width - small.shape[1]
    return cv2.copyMakeBorder(small, rows // 2, rows - rows // 2, cols // 2, cols - cols // 2, cv2.BORDER_REFLECT)


def test_a_jpeg_30_copy_of_the_example_is_still_segmented(tmp_path):
    # JPEG 30 passes with the shipped network; its 8-bit and 16-bit grey variants do not yet (0.53 and 0.08,
    # bench.robustness.imagery).
    path = tmp_path / "house.jpg"
    cv2.imwrite(str(path), cv2.imread(str(EXAMPLE_IMAGE)), [cv2.IMWRITE_JPEG_QUALITY, 30])
    found = centre_buildings(load_roofnet(ROOF_CHECKPOINT), [read_image(path)])[0].mask
    assert iou(found, read_mask(EXAMPLE_MASK)) >= 0.8


def test_segment_with_the_gsd_finds_the_same_house_at_two_zooms(tmp_path):
    """The example at 0.1 m/px (--gsd) and zoomed out 3 times at 0.3 m/px (from a world file): the house, 3 times
    smaller in the frame, is read again at the network's framing, so the two masks agree."""
    factor, gsd = 3, 0.1
    wide = tmp_path / "wide.png"
    cv2.imwrite(str(wide), zoomed_out(cv2.imread(str(EXAMPLE_IMAGE)), factor))
    wide.with_suffix(".pgw").write_text(f"{gsd * factor}\n0\n0\n{-gsd * factor}\n1000\n2000\n")
    near, far = tmp_path / "near.png", tmp_path / "far.png"
    done = run_cli("segment", EXAMPLE_IMAGE, "--gsd", gsd, "--out", near, *CHECKPOINT_FLAG)
    assert done.returncode == 0, done.stderr
    assert "GSD is unknown" not in done.stdout
    done = run_cli("segment", wide, "--out", far, *CHECKPOINT_FLAG)
    assert done.returncode == 0, done.stderr
    assert "GSD is unknown" not in done.stdout  # the world file's
    near_mask, far_mask = read_mask(near), read_mask(far)
    height, width = near_mask.shape
    small = (height // factor, width // factor)
    top, left = (height - small[0]) // 2, (width - small[1]) // 2
    # the near mask brought to the far image's pixels
    expected = np.zeros_like(far_mask)
    expected[top:top + small[0], left:left + small[1]] = cv2.resize(near_mask.astype(np.float32), small[::-1],
                                                                   interpolation=cv2.INTER_AREA) > 0.5
    assert iou(far_mask, expected) >= 0.9


def test_segment_without_a_gsd_says_what_it_assumed(tmp_path):
    done = run_cli("segment", EXAMPLE_IMAGE, "--out", tmp_path / "mask.png")
    assert done.returncode == 0, done.stderr
    assert "GSD is unknown" in done.stdout and len(done.stdout.strip().splitlines()) == 2


@pytest.mark.slow
def test_a_given_mask_is_never_refused(tmp_path):
    # A single-colour image: without its mask it is refused (test_roof); with one, the mask is the truth.
    image, mask = tmp_path / "lot.png", tmp_path / "lot_mask.png"
    cv2.imwrite(str(image), np.full((200, 240, 3), (90, 140, 90), np.uint8))
    footprint = np.zeros((200, 240), np.uint8)
    footprint[60:140, 70:170] = 255
    cv2.imwrite(str(mask), footprint)
    done = run_cli("reconstruct", image, "--mask", mask, "--points", 500, "--steps", 0, "--out", tmp_path / "out.ply")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out.ply").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["noise", "grass", "road", "water"])
def test_a_generated_no_building_image_is_refused_and_nothing_is_written(tmp_path, kind):
    (image,) = [pixels for name, pixels in synthetic_negatives(5, seed=0) if name == kind]
    path = tmp_path / f"{kind}.png"
    cv2.imwrite(str(path), image[..., ::-1])
    earlier = tmp_path / "earlier.ply"
    earlier.write_text("an earlier output")
    before = earlier.stat()
    for command in (("reconstruct", path, "--points", 500, "--mesh-out", tmp_path / "out.glb", "--out", earlier),
                    ("segment", path, "--out", tmp_path / "mask.png")):  # the shipped network's presence head
        done = run_cli(*command)
        assert done.returncode == 2, done.stdout
        assert len(done.stderr.strip().splitlines()) == 1 and "no building found" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, earlier.name])
    assert earlier.read_text() == "an earlier output" and earlier.stat().st_mtime_ns == before.st_mtime_ns
