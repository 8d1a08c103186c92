"""bench/figures/render_scene.py renders the add-on's scene headless with Cycles on the CPU (tiny and fast here)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_addon_extension import write_inputs  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.bench]


def test_render_scene_writes_a_png_of_the_cloud_on_its_photo(tmp_path):
    import cv2

    inputs = write_inputs(tmp_path)
    out = tmp_path / "scene.png"
    command = [sys.executable, "-m", "bench.figures.render_scene", "--image", inputs["image"],
               "--mask", inputs["mask"], "--prior", "--points", "3000", "--samples", "2",
               "--width", "80", "--height", "60", "--view", "fitted", "--out", str(out)]
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    picture = cv2.imread(str(out))[..., ::-1].astype(float)
    assert picture.shape == (60, 80, 3)
    photo = cv2.resize(cv2.imread(inputs["image"])[..., ::-1], (80, 60)).astype(float)
    mask = cv2.resize(cv2.imread(inputs["mask"], 0), (80, 60)) > 127
    # The photo plane is lit by the bench's sun and sky: match its brightness to the photo first.
    picture *= photo[~mask].mean(axis=0) / np.maximum(picture[~mask].mean(axis=0), 1e-6)
    # Through the fitted camera the cloud covers the building and the photo shows around it:
    # inside the footprint the picture differs from the photo (coloured points), outside it looks like it.
    inside = np.abs(picture - photo).sum(axis=2)[mask].mean()
    outside = np.abs(picture - photo).sum(axis=2)[~mask].mean()
    assert inside > 3 * outside, (inside, outside)
