"""Camera fitting (Algorithm 1) and the letterbox geometry the fits rely on."""

import numpy as np
import pytest

from engine.core.camera import IMAGE_SIZE, Letterbox, frame_camera
from engine.errors import EngineError
from engine.nets.camera_fit import bbox_iou, cloud_silhouette, fit_camera, mask_bbox, mask_iou, projected_bbox
from engine.core.imaging import letterbox_image, letterbox_mask
from engine.core.masks import polygon_mask
from engine.data.prepare import prepare_building
from engine.roof.prior import normalise

from helpers import house_mesh, make_building


def make_house(roof, width=400, height=300, box=(50.0, 350.0, 60.0, 240.0), count=6000):
    """The house's normalised cloud, its letterboxed label mask and the exact orthographic camera."""
    import trimesh

    vertices, faces, label, label_faces = house_mesh(*box, roof=roof)
    frame = np.stack([vertices[:, 0], -vertices[:, 1], vertices[:, 2]], axis=1)  # x = col, y = -row, z
    sampled, _ = trimesh.sample.sample_surface(trimesh.Trimesh(frame, faces, process=False), count, seed=0)
    centroid, radius, points = normalise(np.asarray(sampled))
    mask = letterbox_mask(polygon_mask(label, label_faces, (height, width)))
    return points, mask, frame_camera(Letterbox(width, height), centroid, radius)


@pytest.fixture(scope="module", params=["gable", "hip"])
def house(request):
    return make_house(request.param)


@pytest.fixture(scope="module")
def hip_house():
    return make_house("hip")


def test_boxes_and_ious():
    mask = np.zeros((20, 20), bool)
    mask[3:7, 5:15] = True
    assert mask_bbox(mask).tolist() == [5, 15, 3, 7]
    assert bbox_iou(np.array([0, 2, 0, 2.0]), np.array([1, 3, 0, 2.0])) == pytest.approx(1 / 3)
    assert bbox_iou(np.array([0, 1, 0, 1.0]), np.array([2, 3, 2, 3.0])) == 0.0
    assert mask_iou(mask, mask) == 1.0
    with pytest.raises(EngineError, match="empty mask"):
        fit_camera(np.random.default_rng(0).normal(size=(50, 3)), np.zeros((224, 224), bool))


def test_exact_camera_is_a_fixed_point(house):
    points, mask, exact = house
    fit = fit_camera(points, mask, "orthographic", initial=exact)
    assert fit.bbox_iou > 0.98 and fit.mask_iou > 0.95  # the letterboxed mask is quantised to whole pixels
    assert np.allclose(fit.translation, exact, atol=0.02)


def test_orthographic_fit_recovers_from_a_poor_start(house):
    points, mask, exact = house
    fit = fit_camera(points, mask, "orthographic", initial=exact + np.array([0.3, -0.2, 0.8]))
    assert fit.bbox_iou > 0.98 and fit.mask_iou > 0.95, fit
    assert np.allclose(fit.translation, exact, atol=0.03)
    fit_default = fit_camera(points, mask, "orthographic")  # the closed-form default start
    assert fit_default.bbox_iou > 0.98 and fit_default.mask_iou > 0.95, fit_default


def test_perspective_fit(hip_house):
    points, mask, exact = hip_house
    for initial in (None, exact + np.array([0.3, -0.2, 1.5])):
        fit = fit_camera(points, mask, "perspective", initial=initial)
        assert fit.bbox_iou > 0.93 and fit.mask_iou > 0.93, fit
        assert fit.translation[2] > points[:, 2].max()  # in front of the whole cloud
        assert fit.iterations >= 1


def test_perspective_cannot_fit_gable_ends():
    """A limit of the model, not of the fit: the gable peaks reach the box's ends at ridge height, so
    perspective magnifies the length of the house more than its width (the eaves), which no translation
    undoes. The image itself is, in effect, orthographic (CONVENTIONS.md)."""
    points, mask, exact = make_house("gable")
    perspective = fit_camera(points, mask, "perspective")
    orthographic = fit_camera(points, mask, "orthographic", initial=exact)
    assert orthographic.bbox_iou > 0.98
    assert perspective.bbox_iou < 0.93


def test_fitted_cameras_of_a_prepared_building_reproject_onto_the_mask(tmp_path):
    make_building(tmp_path, "HOUSE", width=240, height=360, box=(30.0, 200.0, 40.0, 330.0), roof="hip")
    arrays, entry = prepare_building(tmp_path, "HOUSE", points=10000)
    for model in ("orthographic", "perspective"):
        camera = entry["cameras"][model]
        assert camera["bbox_iou"] > 0.93 and camera["mask_iou"] > 0.93, (model, camera)
        box = projected_bbox(arrays["points"].astype(np.float64), arrays[f"camera_{model}"], model)
        assert bbox_iou(box, mask_bbox(arrays["mask"])) == pytest.approx(camera["bbox_iou"])
        silhouette = cloud_silhouette(arrays["points"], arrays[f"camera_{model}"], model)
        assert mask_iou(silhouette, arrays["mask"]) == pytest.approx(camera["mask_iou"])


def test_silhouette_is_faithful(house):
    """Splat radius 0 plus the closing fills the gaps of a sparse cloud without growing the outline."""
    points, mask, exact = house
    silhouette = cloud_silhouette(points, exact)
    assert mask_iou(silhouette, mask) > 0.97
    rows, cols = np.nonzero(silhouette)
    target = mask_bbox(mask)
    assert abs(cols.min() - target[0]) <= 1 and abs(cols.max() + 1 - target[1]) <= 1


@pytest.mark.parametrize("width,height", [(300, 180), (120, 400), (90, 60)])
def test_letterbox_round_trips_pixels(width, height):
    box = Letterbox(width, height)
    cols, rows = np.array([0.0, width / 2, width - 1.0]), np.array([0.0, height / 3, height - 1.0])
    u, v = box.to_square(cols, rows)
    back_c, back_r = box.to_source(u, v)
    assert np.allclose(back_c, cols) and np.allclose(back_r, rows)
    assert (u >= 0).all() and (u <= IMAGE_SIZE).all() and (v >= 0).all() and (v <= IMAGE_SIZE).all()

    # A marked block lands where to_square says its centre goes.
    image = np.zeros((height, width, 3), np.uint8)
    c, r, half = int(width * 0.7), int(height * 0.3), 4
    image[r - half:r + half + 1, c - half:c + half + 1] = 255
    square, lb = letterbox_image(image)
    assert lb == box
    grey = square[..., 0].astype(np.float64)
    ys, xs = np.nonzero(grey > 0)
    weights = grey[ys, xs]
    centre_u, centre_v = box.to_square(c + 0.5, r + 0.5)  # pixel centre in continuous coordinates
    assert np.average(xs + 0.5, weights=weights) == pytest.approx(float(centre_u), abs=0.75)
    assert np.average(ys + 0.5, weights=weights) == pytest.approx(float(centre_v), abs=0.75)
    # The padding is where the letterbox says it is.
    w, h = box.inner_size
    assert square[:box.offset_y].sum() == 0 and square[box.offset_y + h:].sum() == 0
    assert square[:, :box.offset_x].sum() == 0 and square[:, box.offset_x + w:].sum() == 0
