"""Headless Cycles renders of one crop: the aerial view, and the mask as a pass of the building alone.

Both use one orthographic camera over the crop (straight down, or tilted by
the spec's off-nadir angle about the crop's centre); ``as_seen`` moves the
building's points to where that camera shows them, for its label, mesh and
points. The mask pass hides every other object, overrides every material
with white emission on a black world and takes one sample per pixel with a
0.01-pixel filter, so a pixel is white exactly when the building covers its
centre: the convention of the engine's label masks. Every setting changed is
restored afterwards, and files are written to a temporary name in their
folder, then renamed.
"""
from __future__ import annotations

import contextlib
import math
import os

import bpy
import numpy as np
from mathutils import Quaternion, Vector

from ..common.scene import enable_nodes

CAMERA_LIFT_M = 200.0  # how far above the crop's centre the orthographic camera sits


@contextlib.contextmanager
def restored(*pairs):
    """Save attributes ``(owner, name)``, let the block change them, and put them back whatever happens."""
    saved = [(owner, name, getattr(owner, name)) for owner, name in pairs]
    try:
        yield
    finally:
        for owner, name, value in reversed(saved):
            setattr(owner, name, value)


def crop_centre(frame) -> Vector:
    """The point on the ground the crop camera looks at and tilts about: the crop's centre."""
    return Vector((frame.left + frame.width * frame.gsd / 2, frame.top - frame.height * frame.gsd / 2, frame.ground))


def tilt_rotation(tilt_deg: float, tilt_azimuth_deg: float) -> Quaternion:
    """The crop camera's rotation: tilted toward the azimuth (clockwise from north) about a level axis, so the
    image's up stays north."""
    azimuth = math.radians(tilt_azimuth_deg)
    return Quaternion(Vector((-math.cos(azimuth), math.sin(azimuth), 0.0)), math.radians(tilt_deg))


def camera_axes(tilt_deg: float, tilt_azimuth_deg: float) -> np.ndarray:
    """R^T of the crop camera's rotation: rows are its x, y and viewing axes in world coordinates."""
    return np.array(tilt_rotation(tilt_deg, tilt_azimuth_deg).to_matrix()).T


def ground_lean(tilt_deg: float, tilt_azimuth_deg: float) -> np.ndarray:
    """Where an orthorectified tilted view (``as_seen(..., rectify=True)``) shows a point 1 m above the
    ground, from the ground point below it: (east, north) metres, of length tan(tilt), away from the camera."""
    axes = camera_axes(tilt_deg, tilt_azimuth_deg)
    return np.linalg.solve(axes[:2, :2], axes[:2, 2])


def as_seen(world: np.ndarray, frame, tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0,
            rectify: bool = False) -> np.ndarray:
    """World points (N, 3) moved level to where the crop camera shows them, each keeping its height.

    Their x, y are the ground point the nadir view shows at the same pixel (the
    camera's own x, y about the crop's centre), so ``frame.pixels`` of them is
    the pixel they are seen at. Along a tilted viewing ray the height falls
    monotonically, so the highest of these points over a pixel is the one the
    view shows there: a top-down z-buffer of a mesh so moved is what the tilted
    camera sees, and its outline the rendered mask. Nadir: the points unchanged.

    ``rectify``: as an orthophoto shows them, the view resampled onto the ground plane
    (:func:`rectify_image`): the ground in place, a point h above it moved by h times
    :func:`ground_lean`, as roofs lean off their footprints in an aerial orthophoto that is not a true one.
    """
    if tilt_deg == 0:
        return world
    centre = np.array(crop_centre(frame))
    axes = camera_axes(tilt_deg, tilt_azimuth_deg)
    camera = (world - centre) @ axes.T  # rows: R^T (p - centre), the camera's own axes
    level = np.linalg.solve(axes[:2, :2], camera[:, :2].T).T if rectify else camera[:, :2]
    return np.column_stack([centre[0] + level[:, 0], centre[1] + level[:, 1], world[:, 2]])


def rectify_image(path: str, frame, tilt_deg: float, tilt_azimuth_deg: float, nearest: bool = False) -> None:
    """Resample a tilted view (a file the crop camera rendered) onto the ground plane, in place and
    atomically: each pixel shows what the camera saw at that pixel's ground point, as an orthophoto
    rectified to the terrain does. Flat ground keeps its size; the camera's foreshortening by cos(tilt) is
    undone."""
    import cv2

    from ..common.bridge import engine

    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise RuntimeError(f"cannot read the rendered {os.path.basename(path)} to rectify it")
    flip = np.diag([1.0, -1.0])  # rows run south
    ground_to_camera = flip @ camera_axes(tilt_deg, tilt_azimuth_deg)[:2, :2] @ flip
    centre = np.array([frame.width / 2.0 - 0.5, frame.height / 2.0 - 0.5])  # OpenCV: pixel centres at integers
    matrix = np.column_stack([ground_to_camera, centre - ground_to_camera @ centre])
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    rectified = cv2.warpAffine(image, matrix, (frame.width, frame.height), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    done, encoded = cv2.imencode(os.path.splitext(path)[1], rectified, [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not done:
        raise RuntimeError(f"cannot encode the rectified {os.path.basename(path)}")
    with engine("core.files").atomic_path(path) as temporary:
        temporary.write_bytes(encoded.tobytes())


def facing_camera(world: np.ndarray, seen: np.ndarray, polygons) -> list:
    """The polygons whose upper side the view sees: wound the same way seen from the camera (``seen``, from
    as_seen) as from straight above. A tilted view hides a slope steeper than 90 degrees less the tilt that
    faces away from it, such as a mansard's lower slope."""
    def area(xy):
        return float(xy[:, 0] @ np.roll(xy[:, 1], -1) - xy[:, 1] @ np.roll(xy[:, 0], -1))

    return [polygon for polygon in polygons if area(world[polygon, :2]) * area(seen[polygon, :2]) > 0]


@contextlib.contextmanager
def crop_camera(scene, frame, tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0):
    """A temporary orthographic camera looking at ``frame`` (a dataset.Frame), made the scene's camera."""
    data = bpy.data.cameras.new("AIM2PC crop camera")
    camera = bpy.data.objects.new("AIM2PC crop camera", data)
    data.type = "ORTHO"
    data.ortho_scale = max(frame.width, frame.height) * frame.gsd
    data.clip_start, data.clip_end = 0.1, 2 * CAMERA_LIFT_M + 100.0
    target = crop_centre(frame)
    rotation = tilt_rotation(tilt_deg, tilt_azimuth_deg)
    camera.rotation_mode = "QUATERNION"
    camera.rotation_quaternion = rotation
    camera.location = target + rotation @ Vector((0.0, 0.0, CAMERA_LIFT_M))
    scene.collection.objects.link(camera)
    render = scene.render
    with restored((scene, "camera"), (render, "resolution_x"), (render, "resolution_y"),
                  (render, "resolution_percentage"), (render, "pixel_aspect_x"), (render, "pixel_aspect_y")):
        scene.camera = camera
        render.resolution_x, render.resolution_y = frame.width, frame.height
        render.resolution_percentage = 100
        render.pixel_aspect_x = render.pixel_aspect_y = 1.0
        try:
            yield camera
        finally:
            bpy.data.objects.remove(camera)
            bpy.data.cameras.remove(data)


def _saved_cycles(scene):
    render, cycles = scene.render, scene.cycles
    return restored((render, "engine"), (cycles, "device"), (cycles, "samples"), (cycles, "seed"),
                        (cycles, "use_denoising"), (cycles, "use_adaptive_sampling"), (cycles, "use_animated_seed"),
                        (render, "threads_mode"), (render, "threads"), (render, "filepath"),
                        # restored last to first: the format before the modes it allows
                        (render.image_settings, "color_mode"), (render.image_settings, "color_depth"),
                        (render.image_settings, "quality"), (render.image_settings, "file_format"),
                        (scene.view_settings, "view_transform"), (scene.view_settings, "look"),
                        (render, "use_persistent_data"))


def _apply_cycles(scene, samples, seed, threads):
    render, cycles = scene.render, scene.cycles
    render.engine = "CYCLES"
    cycles.device = "CPU"
    cycles.samples = samples
    cycles.seed = seed
    cycles.use_animated_seed = False
    cycles.use_denoising = False
    cycles.use_adaptive_sampling = False  # a fixed sample count: the same work, hence the same pixels, every run
    render.threads_mode = "FIXED" if threads else "AUTO"
    if threads:
        render.threads = threads
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"


PNG_TEXT_CHUNKS = (b"tEXt", b"zTXt", b"iTXt")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def strip_metadata(path: str) -> None:
    """Drop the text Blender and Cycles write into a PNG or JPEG (file name, date, render time), so that the
    same scene and seed give the same bytes; the pixels are not touched."""
    data = open(path, "rb").read()
    kept = []
    if data.startswith(PNG_SIGNATURE):
        kept.append(data[:8])
        at = 8
        while at < len(data):
            length = int.from_bytes(data[at:at + 4], "big")
            chunk = data[at:at + 12 + length]
            if chunk[4:8] not in PNG_TEXT_CHUNKS:
                kept.append(chunk)
            at += 12 + length
    elif data.startswith(b"\xff\xd8"):
        kept.append(data[:2])
        at = 2
        while at < len(data) and data[at] == 0xFF and data[at + 1] != 0xDA:  # segments up to start-of-scan
            length = int.from_bytes(data[at + 2:at + 4], "big")
            segment = data[at:at + 2 + length]
            marker = data[at + 1]
            if not (marker == 0xFE or (0xE1 <= marker <= 0xEF and
                                       (segment[4:10] == b"NeoGeo" or b"Blender:" in segment))):
                kept.append(segment)
            at += 2 + length
        kept.append(data[at:])
    else:
        return
    with open(path, "wb") as handle:
        handle.write(b"".join(kept))


def _render_to(scene, path: str, file_format: str, color_mode: str) -> None:
    """Render the still and move it into ``path`` atomically."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    extension = {"JPEG": ".jpg", "PNG": ".png"}[file_format]
    temporary = os.path.join(folder, f".{os.path.basename(path)}.{os.getpid()}.part{extension}")
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode = file_format, color_mode
    if file_format == "JPEG":
        settings.quality = 95
    else:
        settings.color_depth = "8"
    scene.render.filepath = temporary
    try:
        bpy.ops.render.render(write_still=True)
        if not os.path.isfile(temporary):
            raise RuntimeError(f"Cycles wrote no image for {os.path.basename(path)}")
        strip_metadata(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def render_view(scene, frame, path: str, samples: int = 16, seed: int = 0, threads: int = 0,
                tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0) -> None:
    """The aerial view of the crop as an RGB JPEG."""
    with crop_camera(scene, frame, tilt_deg, tilt_azimuth_deg), _saved_cycles(scene):
        _apply_cycles(scene, samples, seed, threads)
        _render_to(scene, path, "JPEG", "RGB")


def render_mask(scene, building, frame, path: str, threads: int = 0, tilt_deg: float = 0.0,
                tilt_azimuth_deg: float = 0.0) -> None:
    """The building alone, white on black, as an 8-bit grey PNG (white where it covers a pixel's centre)."""
    others = [o for o in scene.objects if o != building and o.type in {"MESH", "CURVE", "SURFACE", "META", "FONT",
                                                                        "VOLUME", "POINTCLOUD", "CURVES"}]
    view_layer = bpy.context.view_layer
    white = bpy.data.materials.new("AIM2PC mask white")
    enable_nodes(white)
    nodes = white.node_tree.nodes
    nodes.clear()
    emission, output = nodes.new("ShaderNodeEmission"), nodes.new("ShaderNodeOutputMaterial")
    emission.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    white.node_tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    black = bpy.data.worlds.new("AIM2PC mask black")
    enable_nodes(black)
    black.node_tree.nodes.get("Background").inputs["Strength"].default_value = 0.0
    cycles, render = scene.cycles, scene.render
    try:
        with crop_camera(scene, frame, tilt_deg, tilt_azimuth_deg), _saved_cycles(scene), \
                restored((view_layer, "material_override"), (scene, "world"), (cycles, "max_bounces"),
                         (cycles, "filter_width"), (cycles, "pixel_filter_type"), (render, "film_transparent"),
                         *[(o, "hide_render") for o in others]):
            _apply_cycles(scene, 1, 0, threads)
            for obj in others:
                obj.hide_render = True
            view_layer.material_override = white
            scene.world = black
            cycles.max_bounces = 0
            cycles.pixel_filter_type = "BOX"
            cycles.filter_width = 0.01
            render.film_transparent = False
            _render_to(scene, path, "PNG", "BW")
    finally:
        bpy.data.materials.remove(white)
        bpy.data.worlds.remove(black)
