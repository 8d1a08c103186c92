"""Synthetic buildings for the Blender generator, without bpy: what to build, and how prepare reads it.

``sample_spec(seed, options)`` draws one building (footprint, roof, heights in
metres, materials, surroundings, sun and camera) from a seeded generator, so
the same seed always gives the same building. ``building_solids(spec)`` turns
it into closed convex solids (vertices in metres, outward triangles) that the
generator unions (and, for parapets, subtracts) with Blender's exact Boolean.
``roof_levels(spec)`` says which heights the finished mesh must have.

Layout written per building NAME next to the RoofGraphDataset layout:
``masks/NAME.png`` (the rendered mask of the building alone), ``points/NAME.npy``
(float32 (N, 3) points sampled in Blender, building frame in source pixels:
x = column, y = -row, z = height) and ``meta/NAME.json`` (this spec, the crop and
the heights). ``generated_inputs`` is what ``engine.data.prepare`` uses from them.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from ..errors import EngineError
from ..settings import GSD_RANGE

ROOFS = ("gable", "hip", "flat", "shed", "pyramid", "mansard")
FOOTPRINTS = ("rectangle", "L", "T", "U", "courtyard")
GROUNDS = ("grass", "asphalt", "soil", "paving")
META_VERSION = 4  # 2: course_m; 3: plant; 4: off nadir, the label, OBJ and points follow the view
FASCIA_M = 0.15  # thickness of a roof's edge where it overhangs the walls
PARAPET_THICKNESS_M = 0.3
PLANT_CLEARANCE_M = 0.3  # free roof between a rooftop unit and the parapet's inner face
MANSARD_LOWER_PITCH_DEG = 70.0  # the steep lower slope of a mansard; the drawn pitch is its upper slope
MANSARD_DEPTH_FRACTION = 0.2  # how far (of the wing's width) the lower slope reaches in from the walls


@dataclass(frozen=True)
class Options:
    """Ranges the generator draws from; each is a physical quantity with its unit in the name."""

    roofs: tuple = ROOFS
    footprints: tuple = FOOTPRINTS
    gsd_m: tuple = (0.05, 0.5)  # metres per pixel of the rendered view
    wing_width_m: tuple = (6.0, 14.0)
    length_m: tuple = (8.0, 30.0)  # the main wing's length
    eave_m: tuple = (3.0, 20.0)  # wall height, ground to the eaves
    pitch_deg: tuple = (15.0, 45.0)
    overhang_m: tuple = (0.2, 0.8)  # drawn for half of the pitched roofs; the others have none
    parapet_m: tuple = (0.3, 1.2)
    course_m: tuple = (0.25, 0.5)  # one tile or sheet course of a sloped roof, measured along the slope
    plant_m: tuple = (0.8, 3.0)  # one side of a rooftop unit on a flat roof (air handling, lift or stair housing)
    plant_height_m: tuple = (0.4, 1.5)
    max_plant: int = 6  # units on one flat roof, drawn from 0 to this
    margin_m: tuple = (3.0, 10.0)  # surroundings around the building's outline in the crop
    sun_elevation_deg: tuple = (20.0, 70.0)
    sun_azimuth_deg: tuple = (0.0, 360.0)  # clockwise from north; one value for a block under one sun
    off_nadir_deg: float = 0.0  # largest tilt of the view from straight down (0: always nadir)
    off_nadir_min_deg: float = 0.0  # smallest tilt, where off_nadir_deg is not 0
    off_nadir_azimuth_deg: tuple = (0.0, 360.0)  # where the camera is seen from the building, clockwise from north
    whole_shadow: bool = False  # grow the crop on the shadow side until the building's whole shadow is in it
    orthorectify: bool = False  # tilted views resampled onto the ground (an orthophoto's lean), not the camera's
    max_trees: int = 8
    max_cars: int = 4
    max_neighbours: int = 3

    def __post_init__(self):
        bad = [r for r in self.roofs if r not in ROOFS]
        if bad or not self.roofs:
            raise EngineError(f"unknown roof type(s) {', '.join(bad) or '(none)'}: choose from {', '.join(ROOFS)}")
        bad = [f for f in self.footprints if f not in FOOTPRINTS]
        if bad or not self.footprints:
            raise EngineError(f"unknown footprint(s) {', '.join(bad) or '(none)'}: choose from {', '.join(FOOTPRINTS)}")
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name.endswith(("_m", "_deg")) and isinstance(value, tuple):
                low, high = value
                if not (math.isfinite(low) and math.isfinite(high)):
                    raise EngineError(f"range {item.name} must be finite numbers (got {low} {high})")
                if not (0 < low <= high) and not (item.name in ("overhang_m", "sun_azimuth_deg", "off_nadir_azimuth_deg") and 0 <= low <= high):
                    raise EngineError(f"range {item.name} must be 0 < MIN <= MAX (got {low} {high})")
        if not GSD_RANGE[0] <= self.gsd_m[0] <= self.gsd_m[1] <= GSD_RANGE[1]:
            raise EngineError(f"--gsd {self.gsd_m[0]:g} {self.gsd_m[1]:g} m per pixel: give values within "
                              f"{GSD_RANGE[0]:g}..{GSD_RANGE[1]:g}")
        if not 0 <= self.off_nadir_deg < 30 or not 0 <= self.off_nadir_min_deg <= self.off_nadir_deg:
            raise EngineError(f"off-nadir tilt must be 0 to 30 degrees, MIN <= MAX (got {self.off_nadir_min_deg} "
                              f"{self.off_nadir_deg})")
        if self.orthorectify and not self.off_nadir_deg:
            raise EngineError("orthorectify resamples tilted views: give an off-nadir tilt too (--off-nadir DEG)")


@dataclass
class BuildingSpec:
    """One building and its scene; every length in metres, every angle in degrees."""

    name: str
    seed: int
    footprint: str
    wings: list  # [x0, y0, x1, y1, ridge axis "x" or "y"] in the building's own frame
    roof: str
    eave_m: float
    pitch_deg: float
    overhang_m: float
    parapet_m: float
    yaw_deg: float  # the building's rotation about its centre
    gsd_m: float
    crop: dict  # left, top (world metres), width, height (pixels)
    off_nadir_deg: float
    off_nadir_azimuth_deg: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    roof_colour: list
    wall_colour: list
    ground: str
    ground_colour: list
    trees: list = field(default_factory=list)  # [x, y, crown radius, height]
    cars: list = field(default_factory=list)  # [x, y, heading, colour r, g, b]
    neighbours: list = field(default_factory=list)  # [x0, y0, x1, y1, eave, ridge]
    course_m: float = 0.0  # the courses' length along a slope; 0: a flat roof's plain covering
    # A flat roof's rooftop units, [x, y, width, depth, height, grey] in the building's own frame: not part of
    # the building (LoD2 leaves them out), so the mask, points, mesh and heights never hold them.
    plant: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def building_seed(run_seed: int, index: int) -> int:
    """A building's own seed: independent of how many buildings the run makes or which worker makes it."""
    return int(hashlib.sha1(f"aim2pc-datagen:{run_seed}:{index}".encode()).hexdigest()[:8], 16)


def building_name(run_seed: int, index: int) -> str:
    """Building ``index`` of the run with ``run_seed``: runs with other seeds never share a name."""
    return f"syn{run_seed}_{index:06d}"


def _uniform(rng, bounds) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _footprint_wings(rng, kind: str, options: Options) -> list:
    width = _uniform(rng, options.wing_width_m)
    length = max(_uniform(rng, options.length_m), width + 1.0)
    half_l, half_w = length / 2, width / 2
    main = [-half_l, -half_w, half_l, half_w, "x"]
    if kind == "rectangle":
        return [main]
    arm_width = float(rng.uniform(options.wing_width_m[0], max(options.wing_width_m[0], min(width, 0.6 * length))))
    reach = float(rng.uniform(0.5, 1.2)) * width  # how far an arm reaches out of the main wing
    if kind == "L":
        return [main, [half_l - arm_width, -half_w, half_l, half_w + reach, "y"]]
    if kind == "T":
        return [main, [-arm_width / 2, 0.0, arm_width / 2, half_w + reach, "y"]]
    if kind == "U":
        return [main, [-half_l, -half_w, -half_l + arm_width, half_w + reach, "y"],
                [half_l - arm_width, -half_w, half_l, half_w + reach, "y"]]
    # courtyard: four wings of one width around an open yard of at least 4 m each way
    length = max(length, 2 * width + 4.0)
    depth = max(float(rng.uniform(0.6, 1.0)) * length, 2 * width + 4.0)
    hl, hd = length / 2, depth / 2
    return [[-hl, -hd, hl, -hd + width, "x"], [-hl, hd - width, hl, hd, "x"],
            [-hl, -hd, -hl + width, hd, "y"], [hl - width, -hd, hl, hd, "y"]]


def _rotate(points: np.ndarray, yaw_deg: float) -> np.ndarray:
    angle = math.radians(yaw_deg)
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def _outline_corners(wings, reach: float) -> np.ndarray:
    return np.array([(x, y) for x0, y0, x1, y1, _ in wings
                     for x in (x0 - reach, x1 + reach) for y in (y0 - reach, y1 + reach)])


def _inside_any(point_local, wings, reach: float) -> bool:
    x, y = point_local
    return any(x0 - reach <= x <= x1 + reach and y0 - reach <= y <= y1 + reach for x0, y0, x1, y1, _ in wings)


def sample_spec(seed: int, options: Options = Options(), name: str | None = None) -> BuildingSpec:
    """One building drawn from ``options`` by a generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    footprint = str(rng.choice(options.footprints))
    roof = str(rng.choice(options.roofs))
    wings = _footprint_wings(rng, footprint, options)
    pitched = roof not in ("flat", "mansard")
    overhang = _uniform(rng, options.overhang_m) if pitched and rng.random() < 0.5 else 0.0
    yaw = float(rng.uniform(0.0, 360.0))
    gsd = float(np.exp(rng.uniform(math.log(options.gsd_m[0]), math.log(options.gsd_m[1]))))  # even per octave
    margin = _uniform(rng, options.margin_m)

    corners = _rotate(_outline_corners(wings, overhang), yaw)
    low, high = corners.min(axis=0) - margin, corners.max(axis=0) + margin
    width_px = int(math.ceil((high[0] - low[0]) / gsd))
    height_px = int(math.ceil((high[1] - low[1]) / gsd))
    crop = {"left": float(low[0]), "top": float(low[1] + height_px * gsd), "width": width_px, "height": height_px}

    def free_spot(reach):
        for _ in range(50):
            x, y = rng.uniform(low, high)
            if not _inside_any(_rotate(np.array([[x, y]]), -yaw)[0], wings, reach + overhang + 0.5):
                return float(x), float(y)
        return None

    trees, cars, neighbours = [], [], []
    for _ in range(int(rng.integers(0, options.max_trees + 1))):
        radius = float(rng.uniform(1.0, 3.5))
        spot = free_spot(radius)
        if spot:
            trees.append([*spot, radius, float(rng.uniform(radius * 1.5, radius * 3.5))])
    for _ in range(int(rng.integers(0, options.max_cars + 1))):
        spot = free_spot(2.5)
        if spot:
            cars.append([*spot, float(rng.uniform(0, 360)), *[float(v) for v in rng.uniform(0.05, 0.9, 3)]])
    for _ in range(int(rng.integers(0, options.max_neighbours + 1))):
        # a building beyond one edge of the crop, reaching a few metres into it
        side = int(rng.integers(0, 4))
        size = rng.uniform(8.0, 20.0, 2)
        inset = float(rng.uniform(1.0, min(4.0, margin - 0.5))) if margin > 1.5 else 0.0
        along = 1 if side in (0, 1) else 0
        size[along] = min(size[along], high[along] - low[along])  # a small crop: the neighbour spans its edge
        if side in (0, 1):
            x0 = low[0] - size[0] + inset if side == 0 else high[0] - inset
            y0 = float(rng.uniform(low[1], high[1] - size[1]))
        else:
            y0 = low[1] - size[1] + inset if side == 2 else high[1] - inset
            x0 = float(rng.uniform(low[0], high[0] - size[0]))
        eave = _uniform(rng, options.eave_m)
        neighbours.append([float(x0), float(y0), float(x0 + size[0]), float(y0 + size[1]), eave,
                           eave + float(rng.uniform(0.0, 4.0))])

    spec = BuildingSpec(
        name=name or f"building_{seed}", seed=int(seed), footprint=footprint, wings=wings, roof=roof,
        eave_m=_uniform(rng, options.eave_m), pitch_deg=_uniform(rng, options.pitch_deg), overhang_m=overhang,
        parapet_m=_uniform(rng, options.parapet_m) if roof == "flat" else 0.0, yaw_deg=yaw, gsd_m=gsd, crop=crop,
        off_nadir_deg=float(rng.uniform(options.off_nadir_min_deg, options.off_nadir_deg)) if options.off_nadir_deg
        else 0.0,
        off_nadir_azimuth_deg=_uniform(rng, options.off_nadir_azimuth_deg) % 360.0,
        sun_azimuth_deg=_uniform(rng, options.sun_azimuth_deg) % 360.0, sun_elevation_deg=_uniform(rng, options.sun_elevation_deg),
        roof_colour=[float(v) for v in rng.uniform([0.05, 0.03, 0.02], [0.6, 0.35, 0.3])],
        wall_colour=[float(v) for v in rng.uniform(0.3, 0.9, 3)],
        ground=str(rng.choice(GROUNDS)), ground_colour=[float(v) for v in rng.uniform(0.6, 1.2, 3)],
        trees=trees, cars=cars, neighbours=neighbours)
    # Drawn last, so every other field of a seeded building is what generator version 1 drew.
    spec = replace(spec, course_m=_uniform(rng, options.course_m) if roof != "flat" else 0.0)
    # After that, and for flat roofs only, so every sloped building is what version 2 drew.
    if roof == "flat":
        spec = replace(spec, plant=_rooftop_plant(rng, wings, options))
    spec = _crop_for_tilt(spec, options.orthorectify) if spec.off_nadir_deg else spec
    return _crop_for_shadow(spec) if options.whole_shadow else spec


def _crop_for_shadow(spec: BuildingSpec) -> BuildingSpec:
    """The crop grown on the shadow's side (away from the sun) by the reach of the top's shadow, top / tan(sun
    elevation), and 2 m, so that the whole cast shadow is in view: truth for reading heights from shadows.
    Nothing is drawn, so the rest of the spec is unchanged."""
    reach = roof_levels(spec)["top_m"] / math.tan(math.radians(spec.sun_elevation_deg)) + 2.0
    azimuth = math.radians(spec.sun_azimuth_deg)
    east, north = -math.sin(azimuth) * reach, -math.cos(azimuth) * reach  # where the shadow goes, world metres
    crop, gsd = spec.crop, spec.gsd_m
    grow_x, grow_y = math.ceil(abs(east) / gsd), math.ceil(abs(north) / gsd)
    return replace(spec, crop={"left": crop["left"] - (grow_x * gsd if east < 0 else 0.0),
                               "top": crop["top"] + (grow_y * gsd if north > 0 else 0.0),
                               "width": crop["width"] + grow_x, "height": crop["height"] + grow_y})


def _crop_for_tilt(spec: BuildingSpec, rectified: bool = False) -> BuildingSpec:
    """The crop grown on every side by the most a tilted view moves the building in the image, its top's
    height times the sine of the tilt (the tangent once rectified onto the ground), so that all of it stays
    in view (a whole number of pixels; nothing is drawn, so the rest of the spec is unchanged)."""
    lean = math.tan if rectified else math.sin
    grow = math.ceil(roof_levels(spec)["top_m"] * lean(math.radians(spec.off_nadir_deg)) / spec.gsd_m)
    crop = spec.crop
    return replace(spec, crop={"left": crop["left"] - grow * spec.gsd_m, "top": crop["top"] + grow * spec.gsd_m,
                               "width": crop["width"] + 2 * grow, "height": crop["height"] + 2 * grow})


def _rooftop_plant(rng, wings, options: Options) -> list:
    """Boxes standing on a flat roof, each inside one wing's parapet well: what real flat roofs carry, and
    a cue at the building's scale that a plain sloped roof lacks."""
    plant = []
    clear = PARAPET_THICKNESS_M + PLANT_CLEARANCE_M
    for _ in range(int(rng.integers(0, options.max_plant + 1))):
        x0, y0, x1, y1, _axis = wings[int(rng.integers(len(wings)))]
        width = min(_uniform(rng, options.plant_m), x1 - x0 - 2 * clear)
        depth = min(_uniform(rng, options.plant_m), y1 - y0 - 2 * clear)
        x = float(rng.uniform(x0 + clear + width / 2, x1 - clear - width / 2))
        y = float(rng.uniform(y0 + clear + depth / 2, y1 - clear - depth / 2))
        plant.append([x, y, width, depth, _uniform(rng, options.plant_height_m), float(rng.uniform(0.3, 0.85))])
    return plant


# ---------------------------------------------------------------- geometry

def _hull(points) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and outward triangles of the convex hull of ``points`` (metres)."""
    from scipy.spatial import ConvexHull

    points = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(points)
    triangles = hull.simplices.copy()
    centre = points[hull.vertices].mean(axis=0)
    for i, (a, b, c) in enumerate(triangles):
        if np.dot(np.cross(points[b] - points[a], points[c] - points[a]), points[a] - centre) < 0:
            triangles[i] = (a, c, b)
    used = np.unique(triangles)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    return points[used], remap[triangles]


def _roof_points(u_half: float, v_half: float, roof: str, eave: float, pitch_deg: float, reach: float) -> list:
    """Key points (u, v, z) of a wing's roof solid, ridge along u, walls at |u| = u_half, |v| = v_half.

    ``reach`` is the overhang: the roof planes go on past the walls and down, as real eaves do.
    """
    slope = math.tan(math.radians(pitch_deg))
    ue, ve = u_half + reach, v_half + reach
    low = eave - reach * slope
    rise = v_half * slope
    base = [(su * ue, sv * ve, low - FASCIA_M) for su in (-1, 1) for sv in (-1, 1)]
    edge = [(su * ue, sv * ve, low) for su in (-1, 1) for sv in (-1, 1)]
    if roof == "gable":
        top = [(su * ue, 0.0, eave + rise) for su in (-1, 1)]
    elif roof == "hip":
        ridge = max(u_half - v_half, 0.0)
        top = [(su * ridge, 0.0, eave + rise) for su in (-1, 1)]
    elif roof == "pyramid":
        top = [(0.0, 0.0, eave + rise)]
    elif roof == "shed":  # rises across v from the low wall to the high one; the high side has no overhang
        edge = [(su * ue, -ve, low) for su in (-1, 1)]
        base = [(su * ue, -ve, low - FASCIA_M) for su in (-1, 1)] + [(su * ue, v_half, eave - FASCIA_M)
                                                                      for su in (-1, 1)]
        top = [(su * ue, v_half, eave + 2 * v_half * slope) for su in (-1, 1)]
    elif roof == "mansard":
        depth = MANSARD_DEPTH_FRACTION * 2 * v_half
        brk = eave + depth * math.tan(math.radians(MANSARD_LOWER_PITCH_DEG))
        edge = [(su * u_half, sv * v_half, eave) for su in (-1, 1) for sv in (-1, 1)]
        base = [(su * u_half, sv * v_half, eave - FASCIA_M) for su in (-1, 1) for sv in (-1, 1)]
        inner_u, inner_v = u_half - depth, v_half - depth
        ridge = max(inner_u - inner_v, 0.0)
        top = [(su * inner_u, sv * inner_v, brk) for su in (-1, 1) for sv in (-1, 1)]
        top += [(su * ridge, 0.0, brk + inner_v * slope) for su in (-1, 1)]
    else:
        raise EngineError(f"no roof solid for roof type {roof!r}")
    return base + edge + top


def roof_top_m(spec: BuildingSpec, wing) -> float:
    """The highest point of one wing's roof above the ground, in metres."""
    x0, y0, x1, y1, axis = wing
    v_half = ((y1 - y0) if axis == "x" else (x1 - x0)) / 2
    slope = math.tan(math.radians(spec.pitch_deg))
    if spec.roof == "flat":
        return spec.eave_m + spec.parapet_m
    if spec.roof == "shed":
        return spec.eave_m + 2 * v_half * slope
    if spec.roof == "mansard":
        depth = MANSARD_DEPTH_FRACTION * 2 * v_half
        return spec.eave_m + depth * math.tan(math.radians(MANSARD_LOWER_PITCH_DEG)) + (v_half - depth) * slope
    return spec.eave_m + v_half * slope


def roof_levels(spec: BuildingSpec) -> dict:
    """Heights (metres) the finished building must have: ground 0, eaves, top, and a mansard's break."""
    levels = {"ground_m": 0.0, "eave_m": spec.eave_m, "top_m": max(roof_top_m(spec, w) for w in spec.wings)}
    if spec.roof == "mansard":
        widths = [((y1 - y0) if a == "x" else (x1 - x0)) for x0, y0, x1, y1, a in spec.wings]
        levels["break_m"] = [spec.eave_m + MANSARD_DEPTH_FRACTION * w * math.tan(math.radians(MANSARD_LOWER_PITCH_DEG))
                             for w in widths]
    return levels


def building_solids(spec: BuildingSpec) -> tuple[list, list]:
    """Closed convex solids (vertices (V, 3) metres in the building's own frame, triangles (T, 3)) whose
    union is the building, and the solids to subtract from it afterwards (a flat roof's parapet)."""
    union, subtract = [], []
    for x0, y0, x1, y1, axis in spec.wings:
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2, (y1 - y0) / 2
        if spec.roof == "flat":
            top = spec.eave_m + spec.parapet_m
            union.append(_hull([(cx + sx * hx, cy + sy * hy, z) for sx in (-1, 1) for sy in (-1, 1) for z in (0, top)]))
            t = PARAPET_THICKNESS_M
            subtract.append(_hull([(cx + sx * (hx - t), cy + sy * (hy - t), z) for sx in (-1, 1) for sy in (-1, 1)
                                   for z in (spec.eave_m, top + 1.0)]))
            continue
        walls = [(cx + sx * hx, cy + sy * hy, z) for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, spec.eave_m)]
        u_half, v_half = (hx, hy) if axis == "x" else (hy, hx)
        roof = []
        for u, v, z in _roof_points(u_half, v_half, spec.roof, spec.eave_m, spec.pitch_deg, spec.overhang_m):
            roof.append((cx + u, cy + v, z) if axis == "x" else (cx + v, cy + u, z))
        if spec.overhang_m > 0:
            union.extend([_hull(walls), _hull(roof)])
        else:  # the roof stands on the walls: one convex solid
            union.append(_hull(walls + roof))
    return union, subtract


# ---------------------------------------------------------------- records and prepare's side

def neighbour_solid(neighbour) -> tuple[np.ndarray, np.ndarray]:
    """A neighbouring building: a box to its eaves under a ridge along its longer side."""
    x0, y0, x1, y1, eave, ridge = neighbour
    if x1 - x0 >= y1 - y0:
        top = [(x, (y0 + y1) / 2, ridge) for x in (x0, x1)]
    else:
        top = [((x0 + x1) / 2, y, ridge) for y in (y0, y1)]
    return _hull([(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (0.0, eave)] + top)


def meta_record(spec: BuildingSpec, points: int, samples: int) -> dict:
    """What meta/NAME.json holds: the spec, the heights it must have, and how it was rendered."""
    return {"version": META_VERSION, **spec.to_dict(), "levels": roof_levels(spec),
            "points": int(points), "samples": int(samples)}


def write_json(path, data) -> None:
    from ..core.files import atomic_path

    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(data, indent=1, sort_keys=True))


def generated_inputs(source, name: str, shape, points: int):
    """The rendered mask (bool (H, W)) and Blender-sampled points (building frame, source pixels) of a
    generated building, each None where its file is absent, so prepare falls back to the label and mesh."""
    from ..core.masks import read_mask

    source = Path(source)
    mask_path, points_path = source / "masks" / f"{name}.png", source / "points" / f"{name}.npy"
    mask = read_mask(mask_path, shape) if mask_path.is_file() else None
    cloud = None
    if points_path.is_file():
        try:
            cloud = np.load(points_path, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise EngineError(f"unreadable points file {points_path.name}: {error}; regenerate the building") from None
        if cloud.ndim != 2 or cloud.shape[1] != 3 or not np.all(np.isfinite(cloud)):
            raise EngineError(f"points file {points_path.name} is not finite (N, 3) points; regenerate the building")
        if len(cloud) < points:
            raise EngineError(f"points file {points_path.name} holds {len(cloud)} points but {points} are asked: "
                              f"prepare with --points {len(cloud)} or regenerate with --points {points}")
        cloud = cloud[:points].astype(np.float64)  # stored in random order, so any prefix is a uniform sample
    return mask, cloud


def generated_levels(source, name: str) -> np.ndarray | None:
    """[eave, top] of a generated building in source pixels (its levels in metres over its GSD), or None.

    The roof network's relative height is (h - eave) / (top - eave); the
    RoofGraphDataset has one eave and ridge for all, a generated building its own.
    """
    path = Path(source) / "meta" / f"{name}.json"
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
        levels, gsd = meta["levels"], float(meta["gsd_m"])
        eave, top = float(levels["eave_m"]) / gsd, float(levels["top_m"]) / gsd
    except (ValueError, KeyError, TypeError):
        return None  # a modelled export (no levels): the dataset's constants apply
    return np.array([eave, top], dtype=np.float64)
