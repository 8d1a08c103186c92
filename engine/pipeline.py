"""The reconstruction pipeline: image and mask in, building point cloud out.

It composes the pieces the way a diffusers pipeline does: inputs are read and
letterboxed, the roof network reads the roof (and, when none is given, the
mask) from the photo (engine.roof), their extrusion gives the start of the
reverse process and the inference frame and camera (engine.prior),
the model's per-pixel conditioning is computed once, and a scheduler runs the
reverse process. ``progress`` and ``cancel`` let a caller on another thread
(the Blender add-on) follow and stop the work between diffusion steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .camera import Letterbox
from .diffusion import make_scheduler
from .errors import EngineError
from .imaging import check_mask, letterbox_image, letterbox_mask, masked_sobel, read_image, read_mask, unletterbox
from .io import load_model
from .model import image_tensors
from .prior import EAVE_HEIGHT, PRIOR_SEED, RIDGE_HEIGHT, BuildingPrior


class Cancelled(Exception):
    """The caller cancelled the reconstruction between two diffusion steps."""


@dataclass
class Reconstruction:
    points: np.ndarray  # (N, 3) building frame: x = column, y = -row, z = height; source pixels or metres
    normalised: np.ndarray  # (N, 3) in the model's normalised frame
    centroid: np.ndarray  # the normalised frame inside the building frame (building units)
    radius: float
    camera: np.ndarray  # the inference camera: translation in the normalised frame (engine.camera)
    camera_model: str
    fitted_camera: np.ndarray  # AIM2PC's Algorithm 1 fitted to the reconstructed cloud and the mask
    camera_fit: dict  # its bounding-box and mask IoU
    image_size: tuple  # (width, height) of the source image
    letterbox: Letterbox
    mask: np.ndarray  # (H, W) source-resolution building mask
    units_per_pixel: float
    roof_heights: np.ndarray | None = None  # (H, W) roof height per source pixel, output units (0 off the mask)
    settings: dict = field(default_factory=dict)

    @property
    def heights(self) -> np.ndarray:
        return self.points[:, 2]


def resolve_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise EngineError("device 'cuda' was asked for but torch sees no CUDA GPU: use --device cpu")
    if device not in ("cpu", "cuda"):
        raise EngineError(f"unknown device {device!r}: use cpu or cuda")
    return torch.device(device)


def sample_cloud(model, scheduler, maps, camera, source_scale, count: int, generator,
                 start: torch.Tensor | None = None, progress=None, cancel=None, start_noise: float = 1.0):
    """Run the reverse process for a batch (B = len(camera)); returns clouds (B, count, 3)."""
    device = camera.device
    x = scheduler.first_sample((len(camera), count, 3), generator, start, start_noise=start_noise).to(device)
    total = len(scheduler.timesteps)
    for index, t in enumerate(scheduler.timesteps):
        if cancel is not None and cancel.is_set():
            raise Cancelled("reconstruction cancelled")
        with torch.no_grad():
            output = model(x, torch.full((len(camera),), t, dtype=torch.long, device=device), maps, camera, source_scale)
        x = scheduler.step(output, index, x, generator)
        if progress is not None:
            progress(index + 1, total)
    return x


def check_settings(points: int, gsd: float | None) -> None:
    if points < 16:
        raise EngineError(f"points must be at least 16, not {points}")
    if gsd is not None and not gsd > 0:
        raise EngineError(f"ground sampling distance must be positive metres per pixel, not {gsd}")


def reconstruct_squares(model, images, masks, letterboxes, points: int = 10000, sampler: str | None = None,
                        steps: int | None = None, seed: int = 0, device="cpu", progress=None, cancel=None,
                        start_t: int | None = None, start_noise: float | None = None, roofs=None):
    """Reconstruct a batch of letterboxed images (S, S, 3) with their masks and roof fields (None: hip rule).

    Returns the priors, the cameras used (B, 3), the clouds (B, points, 3) in
    each prior's normalised frame, and the scheduler (None when no reverse step
    is taken: ``steps`` 0, or a configuration that samples 0 steps by default).
    """
    config = model.config
    device = resolve_device(str(device))
    roofs = [None] * len(masks) if roofs is None else roofs
    priors = [BuildingPrior(mask, box, count=points, seed=PRIOR_SEED, roof=roof)
              for mask, box, roof in zip(masks, letterboxes, roofs)]
    tensors = [image_tensors(image, mask, masked_sobel(image, mask), prior.height_map(), device=device)
               for image, mask, prior in zip(images, masks, priors)]
    image_t, mask_t, sobel_t, height_t = (torch.cat(column) for column in zip(*tensors))
    sampler = sampler or config.sampler
    if config.start == "prior" and sampler == "ddim" and (config.sampler_steps if steps is None else steps) == 0:
        # No reverse step (--steps 0): the start is the result.
        cameras = np.stack([prior.camera_for(config.camera) for prior in priors])
        return priors, cameras, np.stack([prior.normalised for prior in priors]).astype(np.float64), None
    scheduler = make_scheduler(config, sampler, steps, start_t=start_t)
    start_noise = config.start_noise if start_noise is None else start_noise
    generator = torch.Generator().manual_seed(seed)
    cameras = np.stack([prior.camera_for(config.camera) for prior in priors])
    camera = torch.tensor(cameras, dtype=torch.float32, device=device)
    source_scale = torch.tensor([prior.radius for prior in priors], dtype=torch.float32, device=device)
    start = None
    if config.start == "prior":
        start = torch.tensor(np.stack([prior.normalised for prior in priors]), dtype=torch.float32)
    with torch.no_grad():
        maps = model.condition_maps(image_t, mask_t, sobel_t, height_t)
    clouds = sample_cloud(model, scheduler, maps, camera, source_scale, points, generator, start, progress, cancel,
                          start_noise)
    return priors, cameras, clouds.cpu().numpy().astype(np.float64), scheduler


ROOF_SOURCES = ("network", "hip")


def source_roof_heights(relative: np.ndarray, mask: np.ndarray, letterbox: Letterbox) -> np.ndarray:
    """A letterboxed relative roof field as heights (source pixels) per source pixel, 0 off ``mask``."""
    relative = unletterbox(relative, letterbox)
    return np.where(mask, EAVE_HEIGHT + (RIDGE_HEIGHT - EAVE_HEIGHT) * relative, 0.0).astype(np.float32)


def reconstruct_arrays(model, image: np.ndarray, mask: np.ndarray | None, points: int = 10000,
                       sampler: str | None = None, steps: int | None = None, seed: int = 0, device="cpu",
                       gsd: float | None = None, progress=None, cancel=None, start_t: int | None = None,
                       start_noise: float | None = None, roofnet=None, roof: str = "network",
                       name: str = "the image") -> Reconstruction:
    """Reconstruct from an RGB image (H, W, 3) and its boolean mask (H, W), or None to find it, with loaded models.

    ``roof`` says where the start's roof comes from: "network" (``roofnet``
    reads it from the photo) or "hip" (the hip rule of the mask alone).
    """
    from .fitting import fit_camera  # scipy: Powell's method
    from .roof.segment import read_roofs, source_mask

    check_settings(points, gsd)
    if roof not in ROOF_SOURCES:
        raise EngineError(f"unknown roof source {roof!r}: use one of {', '.join(ROOF_SOURCES)}")
    square, letterbox = letterbox_image(image)
    mask_source = "network" if mask is None else "given"
    square_mask = None if mask is None else letterbox_mask(mask)
    relative = None
    if roof == "network" or mask is None:
        if roofnet is None:
            raise EngineError("reading the roof (or finding the mask) needs the roof network: pass roofnet")
        (reading,) = read_roofs(roofnet, [square], [square_mask], [name], device)
        if mask is None:
            mask, square_mask = source_mask(reading, letterbox), reading.square_mask
        relative = reading.relative if roof == "network" else None
    (prior,), (camera,), (normalised,), scheduler = reconstruct_squares(
        model, [square], [square_mask], [letterbox], points, sampler, steps, seed, device, progress, cancel,
        start_t, start_noise, [relative])
    fit = fit_camera(normalised, square_mask, model.config.camera, initial=camera)
    units = 1.0 if gsd is None else float(gsd)
    building = prior.to_building(normalised) * units
    field_heights = None if relative is None else source_roof_heights(relative, mask, letterbox) * units
    return Reconstruction(
        points=building.astype(np.float32), normalised=normalised.astype(np.float32),
        centroid=prior.centroid * units, radius=prior.radius * units, camera=camera,
        camera_model=model.config.camera, fitted_camera=fit.translation,
        camera_fit={"bbox_iou": fit.bbox_iou, "mask_iou": fit.mask_iou},
        image_size=(image.shape[1], image.shape[0]), letterbox=letterbox, mask=mask, units_per_pixel=units,
        roof_heights=field_heights,
        settings={"config": model.config.name, "points": points, "sampler": sampler or model.config.sampler,
                  "steps": len(scheduler.timesteps) if scheduler else 0,
                  "start_t": scheduler.timesteps[0] + 1 if scheduler else None, "seed": seed,
                  "device": str(device), "gsd": gsd, "roof": roof, "mask": mask_source})


def building_mask(mask, shape) -> np.ndarray | None:
    """The one place a given mask becomes the pipeline's: a file, a boolean array, or None (the roof network finds it)."""
    if mask is None:
        return None
    if isinstance(mask, np.ndarray):
        array = mask.astype(bool)
        check_mask(array, "array", shape)
        return array
    return read_mask(mask, shape)  # read_mask checks size and emptiness


def outline_mask(image, vertices: np.ndarray, faces) -> np.ndarray:
    """A drawn outline (vertices (V, 2) in the image's pixels, polygons as vertex lists) as the image's mask."""
    from .imaging import polygon_mask

    height, width = read_image(image).shape[:2]
    mask = polygon_mask(np.asarray(vertices, dtype=np.float64), faces, (height, width))
    check_mask(mask, "of the drawn outline", (height, width))
    return mask


def reconstruct(image, mask=None, checkpoint=None, points: int = 10000, sampler: str | None = None,
                steps: int | None = None, seed: int = 0, device: str = "cpu", gsd: float | None = None,
                progress=None, cancel=None, start_t: int | None = None, start_noise: float | None = None,
                roof_checkpoint=None, roof: str = "network", eave_height: float | None = None,
                ridge_height: float | None = None, storeys: float | None = None) -> Reconstruction:
    """Reconstruct the building in an image file (with its mask file, or None to find it) using a checkpoint
    (default: bundled) and the roof network (``roof_checkpoint``, default: bundled).

    With ``gsd`` the cloud is in metres, its heights from ``engine.geo.heights.building_heights`` (the
    eave and ridge or storeys given here, else the default); without, in source pixels.
    """
    from .roof.weights import load_roofnet

    rgb = read_image(image)
    given = building_mask(mask, rgb.shape[:2])
    asked = {"eave height": eave_height, "ridge height": ridge_height, "storeys": storeys}
    if gsd is None and any(value is not None for value in asked.values()):
        raise EngineError("heights in metres need the image's ground sampling distance: give --gsd "
                          "(metres per pixel) or a georeferenced image")
    check_settings(points, gsd)
    torch_device = resolve_device(device)
    model, _ = load_model(checkpoint, torch_device)
    roofnet = load_roofnet(roof_checkpoint, torch_device) if roof == "network" or given is None else None
    result = reconstruct_arrays(model, rgb, given, points, sampler, steps, seed, device, None, progress, cancel,
                                start_t, start_noise, roofnet, roof, name=str(image))
    if gsd is None:
        return result
    from .geo.heights import building_heights, metric_reconstruction, roof_half_span

    heights = building_heights(roof_half_span(result.mask, gsd), eave_height, ridge_height, storeys)
    return metric_reconstruction(result, gsd, heights)
