import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO
from engine.core.files import read_ply
from engine.errors import Cancelled
from engine.diffusion.samplers import make_scheduler
from engine.pipeline import ReconstructionPipeline, reconstruct


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow
def test_reconstruct_command_writes_the_cloud_in_the_building_frame(tmp_path, tiny_checkpoint):
    out = tmp_path / "house.ply"
    done = run_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                   "--points", 3000, "--steps", 4, "--out", out)
    assert done.returncode == 0, done.stderr
    points, extra = read_ply(out)
    assert points.shape == (3000, 3)
    np.testing.assert_array_equal(extra["height"], points[:, 2])
    mask = cv2.imread(str(EXAMPLE_MASK), cv2.IMREAD_GRAYSCALE) > 127
    rows, cols = np.nonzero(mask)
    # x = column, y = -row, z = height: the cloud stands on its footprint.
    assert cols.min() - 15 < np.percentile(points[:, 0], 1) and np.percentile(points[:, 0], 99) < cols.max() + 15
    assert -rows.max() - 15 < np.percentile(points[:, 1], 1) and np.percentile(points[:, 1], 99) < -rows.min() + 15
    assert "4/4" in done.stderr  # the progress bar reached the last diffusion step


@pytest.mark.slow
def test_same_seed_same_cloud_other_seed_other_cloud(tiny_checkpoint):
    # The full forward noise on the start, so that the seed matters (a sweep's scheduler of its own).
    pipeline = ReconstructionPipeline.from_checkpoints(tiny_checkpoint)
    pipeline.scheduler = make_scheduler(pipeline.config, "ddim", 3, start_noise=1.0)

    def cloud(seed):
        return reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, pipeline=pipeline, points=500, seed=seed).points

    np.testing.assert_array_equal(cloud(1), cloud(1))
    assert np.abs(cloud(1) - cloud(2)).max() > 1e-3


def test_ground_sampling_distance_gives_metres(tiny_checkpoint):
    pixels = reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, checkpoint=tiny_checkpoint, points=500, steps=2)
    metres = reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, checkpoint=tiny_checkpoint, points=500, steps=2, gsd=0.1)
    np.testing.assert_allclose(metres.points[:, :2], pixels.points[:, :2] * 0.1, rtol=1e-5, atol=1e-4)
    # Heights are metres from engine.heights.rule (here the default), not pixels times the GSD.
    assert metres.points[:, 2].max() == pytest.approx(metres.settings["top_height"], rel=1e-5)
    assert 3.0 < metres.settings["top_height"] < 20.0


def test_cancel_stops_at_the_next_step(tiny_checkpoint):
    cancel, seen = threading.Event(), []

    def progress(step, total):
        seen.append(step)
        cancel.set()

    with pytest.raises(Cancelled):
        reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, checkpoint=tiny_checkpoint, points=500, steps=5, progress=progress, cancel=cancel)
    assert seen == [1]


# Without a mask the roof network finds the building (tests/test_roof.py): no longer bad input.
@pytest.mark.parametrize("case", ["missing image", "corrupt image", "empty mask", "mask of another size",
                                  "corrupt checkpoint", "corrupt roof network"])
@pytest.mark.slow
def test_bad_input_is_one_clear_line_and_writes_nothing(case, tmp_path, tiny_checkpoint):
    image, mask, checkpoint = EXAMPLE_IMAGE, EXAMPLE_MASK, tiny_checkpoint
    if case == "missing image":
        image = tmp_path / "nowhere.jpg"
    elif case == "corrupt image":
        image = tmp_path / "corrupt.jpg"
        image.write_bytes(b"\xff\xd8 this is not a jpeg")
    elif case == "empty mask":
        mask = tmp_path / "empty.png"
        cv2.imwrite(str(mask), np.zeros((340, 420), np.uint8))
    elif case == "mask of another size":
        mask = tmp_path / "small.png"
        cv2.imwrite(str(mask), np.full((100, 100), 255, np.uint8))
    elif case == "corrupt checkpoint":
        checkpoint = tmp_path / "broken.pt"
        checkpoint.write_bytes(b"garbage")
    out = tmp_path / "out.ply"
    args = ["reconstruct", image, "--mask", mask, "--checkpoint", checkpoint, "--points", 100, "--steps", 1,
            "--out", out]
    if case == "corrupt roof network":
        (tmp_path / "roofnet.pt").write_bytes(b"garbage")
        args += ["--roof-checkpoint", tmp_path / "roofnet.pt"]
    done = run_cli(*args)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip() and "reverse diffusion" not in line]
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()


@pytest.mark.slow
def test_a_16_bit_single_band_image_reads_as_stretched_grey_and_reconstructs_at_true_size(tmp_path):
    from engine.core.imaging import read_image

    grey = cv2.cvtColor(cv2.imread(str(EXAMPLE_IMAGE)), cv2.COLOR_BGR2GRAY).astype(np.uint16) * 16  # 12-bit data
    path = tmp_path / "grey16.png"
    cv2.imwrite(str(path), grey)
    rgb = read_image(path)
    assert rgb.dtype == np.uint8 and rgb.shape == grey.shape + (3,)
    assert (rgb[..., 0] == rgb[..., 2]).all() and rgb.min() == 0 and rgb.max() == 255  # 2-98 % stretch
    sixteen = reconstruct(path, mask=EXAMPLE_MASK, points=2000, gsd=0.05).points
    eight = reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, points=2000, gsd=0.05).points
    np.testing.assert_allclose(np.ptp(sixteen, axis=0), np.ptp(eight, axis=0), rtol=0.05)
    assert 3.0 < sixteen[:, 2].max() < 20.0  # metres, a house's height


def test_reconstruct_writes_all_its_outputs_or_none(tmp_path, capsys):
    """An output that cannot be written is refused before the network runs, so no PLY is left without its
    mesh: a regular file where the mesh's folder should be and, where chattr works (root ignores permission
    bits), an immutable folder."""
    from engine.cli import main

    in_the_way = tmp_path / "a_file"
    in_the_way.write_text("")
    immutable = tmp_path / "immutable"
    immutable.mkdir()
    meshes = [in_the_way / "house.glb"]
    if subprocess.run(["chattr", "+i", str(immutable)], capture_output=True).returncode == 0:
        meshes.append(immutable / "house.obj")
    out = tmp_path / "house.ply"
    try:
        for mesh in meshes:
            code = main(["reconstruct", str(EXAMPLE_IMAGE), "--mask", str(EXAMPLE_MASK), "--out", str(out),
                         "--mesh-out", str(mesh), "--cityjson-out", str(tmp_path / "house.city.json")])
            lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
            assert code == 2 and len(lines) == 1, lines
            assert lines[0].startswith(f"error: cannot write --mesh-out {mesh}"), lines
            assert sorted(path.name for path in tmp_path.iterdir()) == ["a_file", "immutable"]
    finally:
        subprocess.run(["chattr", "-i", str(immutable)], capture_output=True)


def test_staged_outputs_are_moved_into_place_together_or_not_at_all(tmp_path):
    from engine.core.files import staged, write_ply
    from engine.errors import EngineError

    (tmp_path / "old.ply").write_text("the earlier run's")
    cloud, mesh = tmp_path / "old.ply", tmp_path / "meshes" / "house.obj"
    with pytest.raises(RuntimeError):
        with staged(cloud, mesh) as (cloud_at, mesh_at):
            write_ply(cloud_at, np.zeros((4, 3)))
            raise RuntimeError("the mesh failed")
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == ["meshes", "old.ply"]
    assert cloud.read_text() == "the earlier run's"
    with staged(cloud, mesh) as (cloud_at, mesh_at):
        write_ply(cloud_at, np.zeros((4, 3)))
        mesh_at.write_text("o building")
        mesh_at.with_suffix(".mtl").write_text("newmtl roof")  # a companion moves with it
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == [
        "meshes", "meshes/house.mtl", "meshes/house.obj", "old.ply"]
    assert len(read_ply(cloud)[0]) == 4
    # An OSError on output is one line naming the output, not the staging folder.
    (tmp_path / "blocked").write_text("")
    with pytest.raises(EngineError, match=f"cannot write {tmp_path / 'blocked' / 'x.ply'}"):
        with staged(tmp_path / "blocked" / "x.ply") as (at,):
            write_ply(at, np.zeros((4, 3)))
