import numpy as np
import pytest
import torch

from engine.core.camera import FOCAL, Letterbox, PRINCIPAL, frame_camera
from engine.nets.projection import project
from engine.nets.projection import gather_visible, project_conditioning, rasterise


@pytest.mark.parametrize("model", ["orthographic", "perspective"])
def test_point_lands_on_expected_pixel(model):
    camera = torch.tensor([[0.1, -0.2, 2.5]])
    point = torch.tensor([[[0.4, 0.3, 0.5]]])
    uv, depth = project(point, camera, model)
    gain = FOCAL / 2.0 if model == "perspective" else FOCAL / 2.5  # depth 2.0 = 2.5 - 0.5
    assert depth.item() == pytest.approx(2.0)
    assert uv[0, 0, 0].item() == pytest.approx(PRINCIPAL + gain * 0.3)
    assert uv[0, 0, 1].item() == pytest.approx(PRINCIPAL - gain * 0.5)  # north is up the image
    flat, visible, _ = rasterise(uv, depth, 224)
    assert visible.all()
    assert flat.item() == int(PRINCIPAL - gain * 0.5) * 224 + int(PRINCIPAL + gain * 0.3)


@pytest.mark.parametrize("model", ["orthographic", "perspective"])
def test_only_the_nearer_of_two_points_on_a_ray_is_visible(model):
    camera = torch.tensor([[0.0, 0.0, 3.0]])
    # Both on the optical axis: the same pixel for either camera model.
    points = torch.tensor([[[0.0, 0.0, -0.5], [0.0, 0.0, 0.5], [0.9, 0.9, -0.9]]])
    uv, depth = project(points, camera, model)
    _, visible, _ = rasterise(uv, depth, 224, radius=1, tolerance=0.05)
    assert visible.tolist() == [[False, True, True]]


def test_off_image_points_get_zeros_and_a_visibility_flag():
    camera = torch.tensor([[0.0, 0.0, 2.5]])
    points = torch.tensor([[[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]]])
    feature_map = torch.ones(1, 2, 56, 56) * torch.tensor([3.0, 4.0])[None, :, None, None]
    features = project_conditioning(points, camera, feature_map)
    assert features[0, 0].tolist() == [3.0, 4.0, 1.0]
    assert features[0, 1].tolist() == [0.0, 0.0, 0.0]


def test_gradients_reach_the_feature_map():
    feature_map = torch.rand(2, 3, 32, 32, requires_grad=True)
    flat = torch.randint(0, 32 * 32, (2, 10))
    gather_visible(feature_map, flat, torch.ones(2, 10, dtype=torch.bool)).sum().backward()
    assert feature_map.grad.abs().sum() > 0


def test_frame_camera_maps_the_normalised_frame_onto_the_letterbox():
    box = Letterbox(width=500, height=300)
    centroid, radius = np.array([240.0, -160.0, 50.0]), 180.0
    camera = torch.tensor(frame_camera(box, centroid, radius))[None]
    source = np.array([[10.0, 20.0], [490.0, 280.0], [250.0, 150.0]])  # (col, row)
    building = np.stack([source[:, 0], -source[:, 1], np.full(3, 70.0)], axis=1)
    uv, _ = project(torch.tensor((building - centroid) / radius)[None], camera, "orthographic")
    expected = np.stack(box.to_square(source[:, 0], source[:, 1]), axis=1)
    np.testing.assert_allclose(uv[0].numpy(), expected, atol=1e-9)
