"""The reconstruction pipeline: image and mask in, building point cloud out.

``ReconstructionPipeline`` composes the pieces the way a diffusers pipeline
does: it holds the roof network, the refinement model, its scheduler settings
and the height correction, is saved and loaded whole as a folder
(``save_pretrained``, ``from_pretrained``: an index naming each component's
file, sha256 and model card, ``engine.nets.checkpoints``; the shipped one is
``engine/models/aim2pc/``), and one call takes crops (with their masks, or
none to find them) through every stage:

1. letterboxing (``core.imaging``) into the networks' square;
2. the roof network (``roof.reading``) finds the mask where none is given (at the crop's own pixels,
   re-read at the network's framing), and reads the roof field;
3. their extrusion (``roof.prior``) is the start of the reverse process, and gives the
   inference frame and camera;
4. the model's per-pixel conditioning is computed once, and the scheduler
   (``diffusion.samplers``) runs the reverse process.

``progress`` and ``cancel`` let a caller on another thread (the Blender
add-on) follow and stop the work between diffusion steps. The caller holds the
pipeline: nothing here caches a model.

``reconstruct(image, ...)`` is the file-level wrapper: one image file (and
mask) in, one ``Reconstruction`` in the building frame out, in metres when
the GSD is known.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from .core.camera import Letterbox
from .core.imaging import letterbox_image, letterbox_mask, masked_sobel, read_image
from .core.masks import building_mask
from .diffusion.samplers import Scheduler, make_scheduler
from .errors import Cancelled, EngineError
from .nets.checkpoints import (CARDS, COMPONENTS, FILES, SchedulerSettings, atomic_folder, load_model, read_index,
                               read_roofnet, read_scheduler, save_checkpoint, save_roofnet, write_index,
                               write_scheduler)
from .nets.denoiser import image_tensors
from .nets.device import resolve_device
from .roof.prior import PRIOR_SEED, BuildingPrior
from .roof.reading import RoofReading, centre_buildings, read_roofs, source_roof_heights
from .settings import ReconstructSettings


@dataclass
class Reconstruction:
    points: np.ndarray  # (N, 3) building frame: x = column, y = -row, z = height; source pixels or metres
    normalised: np.ndarray  # (N, 3) in the model's normalised frame
    centroid: np.ndarray  # the normalised frame inside the building frame (building units)
    radius: float
    camera: np.ndarray  # the inference camera: translation in the normalised frame (engine.core.camera)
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


@dataclass
class PipelineOutput:
    """What one call of the pipeline made, one entry per crop, in the order given."""

    clouds: np.ndarray  # (B, points, 3) each in its start's normalised frame
    starts: list[BuildingPrior]  # the extrusion each reverse process started from, with its frame
    masks: list[np.ndarray]  # (S, S) letterboxed building masks used: given, or found by the roof network
    readings: list[RoofReading | None]  # what the roof network read (None where it was not asked)
    letterboxes: list[Letterbox]
    cameras: np.ndarray  # (B, 3) the inference cameras
    steps: int  # reverse steps taken; 0: the start is the result
    start_t: int | None  # the first timestep of the reverse process (None without one)
    sampler: str

    def building_points(self, index: int) -> np.ndarray:
        """Crop ``index``'s cloud in its building frame (source pixels: x = column, y = -row, z = height)."""
        return self.starts[index].to_building(self.clouds[index])

    def roof_heights(self, index: int, mask: np.ndarray) -> np.ndarray | None:
        """Crop ``index``'s roof field as heights per source pixel (0 off ``mask``), None without a reading."""
        reading = self.readings[index]
        if reading is None:
            return None
        return source_roof_heights(reading.relative, mask, self.letterboxes[index])


class ReconstructionPipeline:
    """The roof network, the refinement model, its scheduler settings and the height correction, composed."""

    def __init__(self, model, roofnet=None, scheduler: Scheduler | None = None, device="cpu",
                 checkpoint_extra: dict | None = None, *, scheduler_settings: SchedulerSettings | None = None,
                 height_correction=None, roofnet_extra: dict | None = None, cards: dict | None = None):
        self.device = resolve_device(str(device))
        self.checkpoint_extra = checkpoint_extra or {}  # what the checkpoint says of its training (its step)
        self.roofnet_extra = roofnet_extra or {}  # what the roof network's checkpoint says of its training
        self.model = model
        self.roofnet = roofnet
        self.config = model.config
        # The sampler and steps a call takes unless told (default: the refinement configuration's own)
        self.scheduler_settings = scheduler_settings or SchedulerSettings.of_config(model.config)
        # None: a scheduler of the settings, built per call (see scheduler_for); a Scheduler: a sweep's, every call
        self.scheduler = scheduler
        self.height_correction = height_correction  # an engine.heights.correction.HeightCorrection, or None
        self.cards = dict(cards or {})  # component -> its model card (Markdown), as save_pretrained writes it

    @classmethod
    def from_pretrained(cls, folder=None, device="cpu", *, checkpoint=None, roof_checkpoint=None,
                        roof_network: bool = True) -> "ReconstructionPipeline":
        """The pipeline saved in ``folder`` (None: the shipped one, ``engine/models/aim2pc/``): every component
        its index names, each file's sha256 checked first; a missing file, a changed one or a malformed index
        is refused in one EngineError naming the file and the fix.

        ``checkpoint`` and ``roof_checkpoint``: a refinement and a roof network of one's own in place of the
        folder's (a refinement given so brings its configuration's sampler and steps); ``roof_network`` False
        loads no roof network (the hip rule with given masks)."""
        from .heights.correction import HeightCorrection

        index = read_index(folder)
        torch_device = resolve_device(str(device))
        cards = {}
        if checkpoint is None:
            model, payload = load_model(index.verified("refinement"), torch_device)
            scheduler_settings = read_scheduler(index.verified("scheduler"))
            cards.update(refinement=index.card_text("refinement"), scheduler=index.card_text("scheduler"))
        else:
            model, payload = load_model(checkpoint, torch_device)
            scheduler_settings = SchedulerSettings.of_config(model.config)
            cards.update(refinement=given_card("refinement", checkpoint), scheduler=given_card("scheduler", checkpoint))
        roofnet, roof_payload = None, {}
        if roof_network:
            roofnet, roof_payload = read_roofnet(roof_checkpoint or index.verified("roofnet"), torch_device)
            cards["roofnet"] = index.card_text("roofnet") if roof_checkpoint is None else \
                given_card("roofnet", roof_checkpoint)
        correction = HeightCorrection(index.verified("height_correction"))
        cards["height_correction"] = index.card_text("height_correction")
        return cls(model, roofnet, device=torch_device, checkpoint_extra=payload.get("extra"),
                   scheduler_settings=scheduler_settings, height_correction=correction,
                   roofnet_extra=roof_payload.get("extra"), cards={k: v for k, v in cards.items() if v})

    @classmethod
    def from_checkpoints(cls, checkpoint=None, roof_checkpoint=None, device="cpu", roof_network: bool = True):
        """The shipped pipeline with the refinement ``checkpoint`` and the roof network ``roof_checkpoint`` in
        place of its own where given (``from_pretrained`` of the shipped folder; the roof network skipped when
        ``roof_network`` is False, for the hip rule with given masks)."""
        return cls.from_pretrained(None, device, checkpoint=checkpoint, roof_checkpoint=roof_checkpoint,
                                   roof_network=roof_network)

    def save_pretrained(self, folder) -> Path:
        """Write the pipeline whole into ``folder``, as ``from_pretrained`` loads it: each component's file, its
        model card and the index with their sha256. Atomic: it is written into a temporary folder beside
        ``folder``, which then takes its place (an existing pipeline folder is replaced; another folder with
        files is refused). A sweep's ``scheduler`` is not saved: the scheduler settings are."""
        folder = Path(folder)
        missing = [COMPONENTS[name] for name, part in (("roofnet", self.roofnet),
                                                        ("height_correction", self.height_correction)) if part is None]
        if missing:
            raise EngineError(f"cannot save the pipeline to {folder}: it lacks {' and '.join(missing)} (load it "
                              f"with every component: from_pretrained without roof_network=False)")
        with atomic_folder(folder) as temporary:
            save_roofnet(temporary / FILES["roofnet"], self.roofnet, self.roofnet_extra)
            save_checkpoint(temporary / FILES["refinement"], self.model, self.config, self.checkpoint_extra)
            write_scheduler(temporary / FILES["scheduler"], self.scheduler_settings)
            write_height_correction(temporary / FILES["height_correction"], self.height_correction)
            for name in COMPONENTS:
                (temporary / CARDS[name]).write_text(self.cards.get(name) or given_card(name, None), encoding="utf-8")
            write_index(temporary, {name: {"file": FILES[name], "card": CARDS[name]} for name in COMPONENTS})
        return folder

    @property
    def sampling_config(self):
        """The refinement's configuration with the pipeline's scheduler settings as its sampler and steps."""
        settings = self.scheduler_settings
        return replace(self.config, sampler=settings.sampler, sampler_steps=settings.steps)

    def scheduler_for(self, sampler: str | None, steps: int | None) -> Scheduler | None:
        """The scheduler of one call: the pipeline's own when it was given one (a sweep's), else the
        scheduler settings' sampler and steps or those asked for; None when no reverse step is taken (0 steps
        from a prior start)."""
        if self.scheduler is not None:
            return self.scheduler
        config = self.sampling_config
        sampler = sampler or config.sampler
        if config.start == "prior" and sampler == "ddim" and (config.sampler_steps if steps is None else steps) == 0:
            return None
        return make_scheduler(config, sampler, steps)

    def __call__(self, crops, masks=None, *, letterboxes: list[Letterbox] | None = None, points: int = 10000,
                 roof: str = "network", sampler: str | None = None, steps: int | None = None, seed: int = 0,
                 names: list[str] | None = None, strict: bool = True, progress=None, cancel=None) -> PipelineOutput:
        """Reconstruct a batch of crops, all through the networks at once.

        ``crops``: RGB uint8 images (H, W, 3) at source resolution, or, with ``letterboxes``, already
        letterboxed squares (a prepared dataset's items) with the letterbox of each. ``masks``: a boolean
        mask per crop (at the crop's resolution, or letterboxed with ``letterboxes``), None for one the
        roof network finds (the building at the centre; ``strict=False`` takes the nearest one however far).
        ``roof``: "network" (the start's roof read from the photo) or "hip" (the hip rule of the mask).
        """
        ReconstructSettings(points=points, roof=roof, sampler=sampler, steps=steps, seed=seed)  # checks them
        masks = [None] * len(crops) if masks is None else list(masks)
        if letterboxes is None:
            masks = self.find_masks(crops, masks, names=names, strict=strict)
            squares, letterboxes = zip(*(letterbox_image(crop) for crop in crops)) if len(crops) else ((), ())
            square_masks = [None if mask is None else letterbox_mask(mask) for mask in masks]
        else:
            squares, square_masks = list(crops), masks
        squares, letterboxes = list(squares), list(letterboxes)
        readings = [None] * len(squares)
        if roof == "network" or any(mask is None for mask in square_masks):
            self.check_roofnet()
            readings = read_roofs(self.roofnet, squares, square_masks, names, self.device, strict=strict)
            square_masks = [reading.square_mask for reading in readings]
        roofs = [reading.relative for reading in readings] if roof == "network" else [None] * len(squares)
        starts = [BuildingPrior(mask, box, count=points, seed=PRIOR_SEED, roof=field_)
                  for mask, box, field_ in zip(square_masks, letterboxes, roofs)]
        cameras = np.stack([start.camera_for(self.config.camera) for start in starts])
        scheduler = self.scheduler_for(sampler, steps)
        if scheduler is None:  # no reverse step: the start is the result
            clouds = np.stack([start.normalised for start in starts]).astype(np.float64)
        else:
            clouds = self.sample(squares, square_masks, starts, cameras, scheduler, points, seed, progress, cancel)
        return PipelineOutput(clouds=clouds, starts=starts, masks=square_masks, readings=readings,
                              letterboxes=letterboxes, cameras=cameras,
                              steps=len(scheduler.timesteps) if scheduler else 0,
                              start_t=scheduler.timesteps[0] + 1 if scheduler else None,
                              sampler=(sampler or self.scheduler_settings.sampler) if self.scheduler is None else
                              type(self.scheduler).__name__.removesuffix("Scheduler").lower())

    def check_roofnet(self) -> None:
        if self.roofnet is None:
            raise EngineError("reading the roof (or finding the mask) needs the roof network: build the "
                              "pipeline with it")

    def find_masks(self, crops, masks, gsds=None, names: list[str] | None = None, strict: bool = True) -> list:
        """``masks`` with each None replaced by the roof network's mask of the building at the centre of its
        crop (engine.roof.reading.centre_buildings; ``gsds``: metres per pixel per crop, None where unknown); a
        crop with no building there is refused naming it. A mask given is kept: it is the truth."""
        missing = [i for i, mask in enumerate(masks) if mask is None]
        if not missing:
            return list(masks)
        self.check_roofnet()
        gsds = gsds or [None] * len(crops)
        names = names or ["the image"] * len(crops)
        found = centre_buildings(self.roofnet, [crops[i] for i in missing], [gsds[i] for i in missing],
                               [names[i] for i in missing], self.device, strict)
        masks = list(masks)
        for i, building in zip(missing, found):
            masks[i] = building.mask
        return masks

    def sample(self, squares, square_masks, starts, cameras, scheduler: Scheduler, points: int, seed: int,
               progress=None, cancel=None) -> np.ndarray:
        """The reverse process for a batch: clouds (B, points, 3) in each start's normalised frame."""
        device = self.device
        tensors = [image_tensors(square, mask, masked_sobel(square, mask), start.height_map(), device=device)
                   for square, mask, start in zip(squares, square_masks, starts)]
        image_t, mask_t, sobel_t, height_t = (torch.cat(column) for column in zip(*tensors))
        generator = torch.Generator().manual_seed(seed)
        camera = torch.tensor(cameras, dtype=torch.float32, device=device)
        source_scale = torch.tensor([start.radius for start in starts], dtype=torch.float32, device=device)
        start = None
        if self.config.start == "prior":
            start = torch.tensor(np.stack([s.normalised for s in starts]), dtype=torch.float32)
        with torch.no_grad():
            maps = self.model.condition_maps(image_t, mask_t, sobel_t, height_t)
        x = scheduler.first_sample((len(camera), points, 3), generator, start).to(device)
        total = len(scheduler.timesteps)
        for index, t in enumerate(scheduler.timesteps):
            if cancel is not None and cancel.is_set():
                raise Cancelled("reconstruction cancelled")
            with torch.no_grad():
                output = self.model(x, torch.full((len(camera),), t, dtype=torch.long, device=device), maps,
                                    camera, source_scale)
            x = scheduler.step(output, index, x, generator)
            if progress is not None:
                progress(index + 1, total)
        return x.cpu().numpy().astype(np.float64)


def reconstruct(image, *, mask=None, gsd: float | None = None, pipeline: ReconstructionPipeline | None = None,
                pipeline_folder=None, checkpoint=None, roof_checkpoint=None, points: int = 10000,
                sampler: str | None = None, steps: int | None = None, seed: int = 0, device: str = "cpu",
                roof: str = "network",
                eave_height: float | None = None, ridge_height: float | None = None, storeys: float | None = None,
                force_gsd: bool = False, heights: str | None = None, sun: dict | None = None,
                height_correction: str = "none", surface=None, photo=None, progress=None,
                cancel=None) -> Reconstruction:
    """Reconstruct the building in an image file (or RGB array) with its mask (a file, a boolean array, or
    None to find it).

    ``pipeline``: the models to use (default: ``ReconstructionPipeline.from_pretrained`` of ``pipeline_folder``,
    None for the shipped one, with ``checkpoint`` and ``roof_checkpoint`` in place of its own where given).
    With ``gsd`` the cloud is in metres, its heights from ``engine.heights.rule.building_heights`` (the eave
    and ridge or storeys given here, else the image's shadow, else the default); without, in source pixels.
    ``heights``: "image", "default" or None (the image when the sun's elevation is known); ``sun``: the sun
    as ``engine.heights.sun.given_sun`` gives it (its azimuth solved from the shadow where None);
    ``height_correction``: "learned" moves the shadow's reading by the pipeline's height correction
    (``engine.heights.correction``), "none" keeps it; what decided, and the sun, go into the result's
    settings. ``force_gsd`` takes a GSD outside the plausible range (engine.settings.check_gsd).
    ``surface``: a surface model (``engine.heights.surface.open_surface_model``) with ``photo``, the image's
    ``engine.geo.orthophoto.Orthophoto``: the building's mask is its footprint in the image's CRS, the model's
    reading comes before the image in the rule, and where the model holds its roof (``SurfaceModel.roof_raster``)
    that roof shapes the cloud and the solid (the settings' ``roof_source``: "surface", else "image").
    """
    from .heights.sun import check_image_heights
    from .nets.camera_fit import fit_camera  # scipy: Powell's method

    ReconstructSettings(points=points, sampler=sampler, steps=steps, seed=seed, device=device, roof=roof, gsd=gsd,
                        force_gsd=force_gsd, eave_height=eave_height, ridge_height=ridge_height,
                        storeys=storeys, heights=heights, height_correction=height_correction,
                        sun_elevation=(sun or {}).get("elevation_deg"))  # checks them
    check_image_heights(heights, sun)
    rgb = read_image(image) if not isinstance(image, np.ndarray) else image
    given = building_mask(mask, rgb.shape[:2])
    if pipeline is None:
        pipeline = ReconstructionPipeline.from_pretrained(pipeline_folder, device, checkpoint=checkpoint,
                                                          roof_checkpoint=roof_checkpoint,
                                                          roof_network=roof == "network" or given is None or (
                                                              gsd is not None and heights != "default"
                                                              and height_correction == "learned"))
    name = "the image" if isinstance(image, np.ndarray) else str(image)
    (found,) = pipeline.find_masks([rgb], [given], [gsd], [name])
    output = pipeline([rgb], [found], points=points, roof=roof, sampler=sampler, steps=steps, seed=seed,
                      names=[name], progress=progress, cancel=cancel)
    start, camera, normalised, letterbox = output.starts[0], output.cameras[0], output.clouds[0], output.letterboxes[0]
    fit = fit_camera(normalised, output.masks[0], pipeline.config.camera, initial=camera)
    # In source pixels; metric_reconstruction below maps it onto metres and heights.
    result = Reconstruction(
        points=start.to_building(normalised).astype(np.float32), normalised=normalised.astype(np.float32),
        centroid=start.centroid, radius=start.radius, camera=camera,
        camera_model=pipeline.config.camera, fitted_camera=fit.translation,
        camera_fit={"bbox_iou": fit.bbox_iou, "mask_iou": fit.mask_iou},
        image_size=(rgb.shape[1], rgb.shape[0]), letterbox=letterbox, mask=found, units_per_pixel=1.0,
        roof_heights=output.roof_heights(0, found) if roof == "network" else None,
        settings={"config": pipeline.config.name, "points": points, "sampler": output.sampler,
                  "steps": output.steps, "start_t": output.start_t, "seed": seed, "device": str(pipeline.device),
                  "gsd": None, "roof": roof, "mask": "network" if given is None else "given"})
    if gsd is None:
        return result
    from .heights.reading import HeightWindow, read_heights
    from .heights.rule import metric_reconstruction

    found_sun, reason, facts = None, None, {"heights": "default", "why": "--heights default"}
    correction = None
    if heights != "default":
        from .heights.shadows import image_sun

        empty = {"azimuth_deg": None, "azimuth_from": None, "elevation_deg": None, "elevation_from": None}
        if (sun or {}).get("date") is not None and sun["elevation_deg"] is None:  # the date's needs the azimuth
            from .heights.calibrate import solved_azimuth

            sun = solved_azimuth(sun, [rgb], [result.mask], [gsd])
        found_sun, facts, reason = image_sun(sun or empty, [rgb], [result.mask], [gsd])
        reason = (sun or {}).get("azimuth_why") or reason
        facts = {"heights": "image" if found_sun else "default", **facts, **({"why": reason} if reason else {})}
        if found_sun is not None and height_correction == "learned":
            if pipeline.height_correction is None:
                raise EngineError("the learned height correction needs the pipeline's height correction: load the "
                                  "pipeline with ReconstructionPipeline.from_pretrained, or use --height-correction "
                                  "none")
            correction = pipeline.height_correction
    roof_fields = None
    if correction is not None and output.readings[0] is not None:  # the roof network's one reading, reused
        from .heights.rise import fields_from_reading

        roof_fields = fields_from_reading(rgb, output.readings[0], letterbox, gsd)
    reading, measured = None, None
    if surface is not None:
        reading, measured = surface_reading(surface, photo, result.mask)
    decided = read_heights(HeightWindow(rgb, result.mask), gsd, eave=eave_height, ridge=ridge_height, storeys=storeys,
                           sun=found_sun, image_reason=reason, correction=correction, roofnet=pipeline.roofnet,
                           roof_fields=roof_fields, surface=reading)
    metric = metric_reconstruction(result, gsd, decided)
    if decided.source != "surface" or measured is None:
        return replace(metric, settings={**metric.settings, "sun": facts, "roof_source": "image"})
    from .heights.surface import roof_shaped_heights

    points = metric.points.copy()
    points[:, 2] = roof_shaped_heights(result.points, measured, decided.base)
    return replace(metric, points=points, roof_heights=measured,
                   settings={**metric.settings, "sun": facts, "roof_source": "surface"})


def surface_reading(surface, photo, mask: np.ndarray) -> tuple:
    """(the surface model's reading of the building, its roof per image pixel or None) with ``mask``, the
    building's pixels of the georeferenced image ``photo``, as its footprint in the image's CRS."""
    if photo is None:
        raise EngineError("a surface model needs the image's georeference: give a GeoTIFF, or a world file beside "
                          "the image")
    from affine import Affine
    from rasterio.features import shapes
    from shapely.geometry import shape

    parts = [shape(geometry) for geometry, _ in shapes(mask.astype(np.uint8), mask=mask,
                                                        transform=Affine(*tuple(photo.transform)[:6]))]
    footprint = max(parts, key=lambda part: part.area)  # the mask's largest part, as the solid's outline
    reading = surface.read(footprint, photo)
    if reading.top is None:
        return reading, None
    return reading, surface.roof_raster(footprint, photo, (0, 0, mask.shape[1], mask.shape[0]), mask, reading.top)[0]


def given_card(name: str, source) -> str:
    """The model card of a component that came without one: what it is and where it was loaded from."""
    what = COMPONENTS[name]
    origin = f"Loaded from `{source}`" if source is not None else "Built in code"
    return (f"# {what[0].upper()}{what[1:]} (`{FILES[name]}`)\n\n"
            f"{origin}; it came with no model card. Say here what it was trained on, how it was "
            f"measured and its limits (the shipped cards in engine/models/aim2pc/ show the form).\n")


def write_height_correction(path, correction) -> None:
    """A HeightCorrection as the checkpoint its constructor loads (tensors and lists), atomically."""
    from .core.files import atomic_path
    from .heights.correction import FEATURES

    data = {"features": list(FEATURES), "mean": torch.from_numpy(np.array(correction.mean, np.float64)),
            "scale": torch.from_numpy(np.array(correction.scale, np.float64)),
            "members": [network.state_dict() for network in correction.members], **correction.extra}
    with atomic_path(path) as temporary:
        torch.save(data, temporary)
