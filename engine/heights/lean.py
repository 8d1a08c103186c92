"""A building's eave height read from its lean in an off-nadir orthophoto, and the view's direction.

An orthophoto rectified to the terrain (not a "true" orthophoto) shows the ground in place and a point h
above it moved by h * tan(off-nadir angle) away from the camera, along one azimuth for a distant camera (a
satellite; an aircraft's photo at the scale of a block). The roof's outline is the footprint's at the
eaves, so it sits off the footprint by eave * tan(off-nadir): :func:`read_lean` finds that offset, and
:func:`lean_eave` turns it into metres with the view.

The view is given as the **view azimuth** (clockwise from north, from the building towards the camera, as
satellite metadata gives it: roofs lean the opposite way) and the **off-nadir angle** (from straight down).
Both may be solved from the image: the azimuth from the direction every building leans in (one camera, one
direction: :func:`solve_view_azimuth`), the angle only against heights known otherwise (the shadows' eaves:
:func:`solve_off_nadir`), since a lean alone cannot tell a tall building in a steep view from a low one in
an oblique view. :func:`combine_cues` weighs the lean's eave with the shadow's.

How the offset is found: the footprint's outline, as a field of outward normals (the gradient of the
blurred footprint), is slid over the image's luminance gradient; the offset whose outline lies on the
strongest edges of the same orientation, on every side of the outline at once (:class:`OutlineEdges`), is
the roof's. At the footprint itself only the walls' feet facing the camera show an edge (the roof hides the
others), so the roof's outline wins wherever the walls are taller than a pixel or two.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .rule import ImageReading, default_roof_rise
from .shadows import check_crop, coarsened, luminance

READ_GSD_M = 0.15  # finer crops are read at this pixel size (a lean of 0.15 m is 1 m of eave at 8.5°)
MAX_OFF_NADIR_DEG = 30.0  # a lean is searched up to this view angle where the view is unknown
TALLEST_LEAN_M = 40.0  # the offset is searched up to the lean of a building this tall
SIDES = 8  # directions of the outline's outward normal, over 360°
COMPARED_M = 3.0  # the peak is compared with the median over offsets of at least this reach
MIN_PEAK = 1.3  # the best offset's edge strength over the median offset's: less, and no outline stands out
MIN_LEAN_M = 0.3  # leans shorter than this do not tell the view's azimuth (a pixel or two)
MIN_EVIDENCE = 0.5  # the solved azimuth's mean evidence below this: no roof leans, or their leans disagree
MIN_PAIRS = 4  # buildings with a lean and a shadow from which leans are checked to grow with height
MIN_LEAN_CORRELATION = 0.3


@dataclass(frozen=True)
class View:
    """The camera's direction seen from the buildings: azimuth clockwise from north (the roofs lean the
    opposite way) and the angle from straight down, degrees (None: unknown)."""

    azimuth_deg: float
    off_nadir_deg: float | None = None

    def lean_direction(self) -> np.ndarray:
        """The unit (east, north) step in which roofs lean: away from the camera."""
        angle = math.radians(self.azimuth_deg)
        return -np.array([math.sin(angle), math.cos(angle)])


@dataclass(frozen=True)
class LeanReading:
    """The roof outline's offset from the footprint: (east, north) metres; ``peak``: the offset's edge
    strength over the median offset's (how clearly the outline stands out); ``sigma_m``: the offset's
    uncertainty along its direction (metres, one standard deviation). ``reason``: why none was read."""

    offset_m: tuple | None
    peak: float = 0.0
    sigma_m: float | None = None
    reason: str | None = None

    @property
    def length_m(self) -> float:
        return float(math.hypot(*self.offset_m)) if self.offset_m else 0.0


class OutlineEdges:
    """For every offset (dc, dr) with |dc|, |dr| <= reach_px of the footprint's outline: how strongly the
    image's edges follow it there, per side of the outline (its outward normal in one of ``SIDES``
    directions): the mean edge strength across that side, in the side's own orientation. :meth:`score`
    takes their geometric mean, weighted by the sides' lengths, so that one weak side pulls it down."""

    def __init__(self, rgb, mask, reach_px: int):
        lum = cv2.GaussianBlur(luminance(rgb), (0, 0), 1.0)
        gx, gy = cv2.Sobel(lum, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(lum, cv2.CV_32F, 0, 1, ksize=3)
        soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.0)
        tx, ty = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)
        strength = np.hypot(tx, ty)
        rows, cols = np.nonzero(strength > 0.05 * strength.max())
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        side = np.minimum(((np.arctan2(-ty, -tx) % (2 * math.pi)) / (2 * math.pi) * SIDES).astype(int), SIDES - 1)
        window = (slice(r0, r1), slice(c0, c1))
        area = (slice(r0, r1 + 2 * reach_px), slice(c0, c1 + 2 * reach_px))

        def padded(image):
            return cv2.copyMakeBorder(image, reach_px, reach_px, reach_px, reach_px, cv2.BORDER_CONSTANT,
                                      value=float("nan"))[area]

        self.maps, self.weights = [], []
        for k in range(SIDES):
            theta = (k + 0.5) * 2 * math.pi / SIDES  # the outward normal, image (column, row) axes
            weights = np.where(side == k, strength, 0.0).astype(np.float32)[window]
            total = float(weights.sum())
            if total < 0.02 * float(strength[window].sum()):
                continue
            response = np.nan_to_num(padded(np.abs(gx * math.cos(theta) + gy * math.sin(theta))))
            self.maps.append(cv2.matchTemplate(response, weights, cv2.TM_CCORR) / total)
            self.weights.append(total)
        coverage = cv2.matchTemplate(np.nan_to_num(padded(np.ones_like(lum))), strength[window].astype(np.float32),
                                     cv2.TM_CCORR)
        self.inside = coverage >= 0.99 * float(strength[window].sum())  # the moved outline stays in the crop
        self.weights = np.array(self.weights)
        self.floor = float(np.median(np.hypot(gx, gy))) + 1e-3  # a side's strength floor: the crop's typical edge

    def score(self) -> np.ndarray:
        """The sides' geometric mean per offset ((2R+1, 2R+1), index [dr + R, dc + R]; NaN where the moved
        outline leaves the crop). The roof's outline has edges on every side; the footprint's own (the walls'
        feet) only on the sides facing the camera, the roof hiding the others."""
        logs = sum(w * np.log(np.maximum(m, 0.0) + self.floor) for m, w in zip(self.maps, self.weights))
        scores = np.exp(logs / self.weights.sum()) - self.floor
        return np.where(self.inside, scores, np.nan).astype(np.float32)


def _lean_scores(rgb, mask, gsd: float, reach_m: float):
    """The crop at the reading GSD and its outline's edges (:class:`OutlineEdges`) over offsets up to
    ``reach_m`` (and at least ``COMPARED_M``, the offsets the peak is compared with): (edges, gsd) or a
    reason."""
    rgb, mask = check_crop(rgb, mask, gsd, "the lean reader")
    rgb, mask, gsd, _ = coarsened(rgb, mask, gsd, READ_GSD_M)
    if mask.sum() < 16:
        return None, gsd, "the footprint is too small in this crop to read its lean"
    reach = int(math.ceil(min(max(reach_m, COMPARED_M) / gsd, max(mask.shape))))
    edges = OutlineEdges(rgb, mask, reach)
    if not edges.inside[reach, reach]:
        return None, gsd, "the crop is too small around the footprint to read its lean"
    return edges, gsd, None


def _along(scores, direction, reach_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Scores at offsets 0, 0.25, 0.5 ... ``reach_px`` pixels along the (east, north) ``direction``."""
    centre = scores.shape[0] // 2
    steps = np.arange(0.0, reach_px + 0.01, 0.25)
    cols, rows = centre + steps * direction[0], centre - steps * direction[1]
    line = cv2.remap(scores, cols.astype(np.float32)[None], rows.astype(np.float32)[None], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))[0]
    return steps, line


def read_lean(rgb, mask, gsd: float, view: View, tallest_m: float = TALLEST_LEAN_M) -> LeanReading:
    """The offset of the building's roof outline from its footprint (``mask``, at the crop's resolution)
    along the ``view``'s lean direction, up to the lean of a ``tallest_m`` building (module docstring)."""
    steepest = view.off_nadir_deg if view.off_nadir_deg is not None else MAX_OFF_NADIR_DEG
    reach_m = tallest_m * math.tan(math.radians(min(steepest, MAX_OFF_NADIR_DEG)))
    edges, gsd, reason = _lean_scores(rgb, mask, gsd, reach_m)
    if reason:
        return LeanReading(None, reason=reason)
    scores = edges.score()
    steps, line = _along(scores, view.lean_direction(), reach_m / gsd)
    usable = np.nan_to_num(line, nan=-np.inf)
    index = int(np.argmax(usable))
    best = float(line[index])
    median = float(np.nanmedian(scores))
    peak = best / median if median > 0 else 0.0
    if peak < MIN_PEAK:
        return LeanReading(None, peak, reason=f"no roof outline stands out beside the footprint (edge strength "
                                              f"{peak:.2f} x the median offset's, at least {MIN_PEAK})")
    near = np.flatnonzero(usable >= best - 0.1 * (best - median))  # offsets within a tenth of the peak's height
    sigma_px = max(0.5, (steps[near.max()] - steps[near.min()]) / 2.0)
    offset = steps[index] * view.lean_direction() * gsd
    return LeanReading((float(offset[0]), float(offset[1])), peak, float(sigma_px * gsd))


def leaning_roof(mask, lean_m, gsd: float) -> np.ndarray:
    """The footprint moved by its roof's lean (east, north metres): the roof's outline as an off-nadir
    orthophoto shows it."""
    mask = np.asarray(mask).astype(np.uint8)
    shift = np.float32([[1, 0, lean_m[0] / gsd], [0, 1, -lean_m[1] / gsd]])
    return cv2.warpAffine(mask, shift, mask.shape[::-1], flags=cv2.INTER_NEAREST) > 0


@dataclass(frozen=True)
class ViewFit:
    """The view's azimuth solved from the buildings' leans (None where none shows): ``evidence``, the mean
    over buildings of how much the best offset along it beats no offset (the peak's edge strength less the
    footprint's own, over the median offset's); ``reason``: why no azimuth was solved."""

    azimuth_deg: float | None
    evidence: float
    buildings: int
    reason: str | None = None


def solve_view_azimuth(crops, masks, gsds, reach_m: float = 8.0, step_deg: float = 2.0) -> ViewFit:
    """One view azimuth for the buildings of one image (crops, footprint masks at the crops' resolution, their
    GSDs): the direction along which their roof outlines stand out most beyond their footprints, summed over
    buildings (one camera: every roof leans the same way). ``reach_m``: the largest lean looked for."""
    maps = []
    for rgb, mask, gsd in zip(crops, masks, gsds):
        edges, read_gsd, reason = _lean_scores(rgb, mask, gsd, reach_m)
        if reason is None:
            scores = edges.score()
            median = float(np.nanmedian(scores))
            if median > 0:
                maps.append((scores, read_gsd, median))
    if not maps:
        return ViewFit(None, 0.0, 0, "no footprint is large enough in its crop to read a lean")

    def evidence(azimuth):
        direction = View(azimuth).lean_direction()
        total = 0.0
        for scores, read_gsd, median in maps:
            steps, line = _along(scores, direction, reach_m / read_gsd)
            beyond = line[steps * read_gsd >= MIN_LEAN_M]
            if np.isfinite(beyond).any():
                total += max(float(np.nanmax(beyond)) - float(line[0]), 0.0) / median
        return total / len(maps)

    azimuths = np.arange(0.0, 360.0, step_deg)
    values = np.array([evidence(a) for a in azimuths])
    best = int(np.argmax(values))
    if values[best] < MIN_EVIDENCE:
        return ViewFit(None, float(values[best]), len(maps),
                       f"no roof stands off its footprint in any direction (evidence {values[best]:.2f}, at least "
                       f"{MIN_EVIDENCE}): a nadir view, or give --view-azimuth")
    return ViewFit(float(azimuths[best]), float(values[best]), len(maps))


def solve_off_nadir(leans, eaves) -> tuple[float | None, str | None]:
    """The view's off-nadir angle (degrees) from lean readings along its azimuth and the eaves in metres known
    otherwise (the shadows', None where unknown): the median of lean over eave; or (None, why not). A lean
    grows with the building's height; footprints that sit off their roofs by a constant (traced from another
    source, shifted) do not, so the leans must rise with the eaves (correlation at least
    ``MIN_LEAN_CORRELATION``) across ``MIN_PAIRS`` buildings or more; fewer cannot tell the two apart (on the real
    Montpellier set one building's offset gave a 25 degree view and a 2.6 m shed 14 m of eave)."""
    pairs = np.array([(lean.length_m, eave) for lean, eave in zip(leans, eaves)
                      if lean.offset_m is not None and eave is not None and eave > 0])
    if not len(pairs):
        return None, ("no building shows both a lean and a shadow to scale the view's angle: give "
                      "--view-off-nadir")
    if len(pairs) < MIN_PAIRS:
        return None, (f"only {len(pairs)} building(s) show both a lean and a shadow, at least {MIN_PAIRS} tell a "
                      f"view's lean from footprints sitting off their roofs: give --view-off-nadir")
    if np.ptp(pairs[:, 0]) > 0 and np.ptp(pairs[:, 1]) > 0:
        correlation = float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1])
        if correlation < MIN_LEAN_CORRELATION:
            return None, (f"the roofs' offsets from their footprints do not grow with the buildings' heights "
                          f"(correlation {correlation:.2f}, at least {MIN_LEAN_CORRELATION}): the footprints sit off "
                          f"the roofs rather than a view leaning them; give --view-off-nadir if it is one")
    return math.degrees(math.atan(float(np.median(pairs[:, 0] / pairs[:, 1])))), None


def lean_eave(reading: LeanReading, view: View) -> tuple[float | None, float | None, str | None]:
    """The eave height (metres) and its uncertainty that a lean reading shows, or (None, None, why not)."""
    if reading.reason:
        return None, None, reading.reason
    if view.off_nadir_deg is None:
        return None, None, "the view's off-nadir angle is unknown: give --view-off-nadir"
    tangent = math.tan(math.radians(view.off_nadir_deg))
    if tangent < 1e-3:
        return None, None, "the view is nadir: roofs do not lean"
    return reading.length_m / tangent, reading.sigma_m / tangent, None


def combine_cues(shadow, lean: tuple, half_span: float) -> ImageReading:
    """A building's eave and top from its shadow (its ``ImageReading``, or None) and its lean (``lean_eave``'s
    (eave, sigma, reason)): the eaves weighted by their inverse variances; the top is that eave plus the
    shadow's rise, or the default's (``default_roof_rise``) where the lean alone was read."""
    lean_value, lean_sigma, lean_reason = lean
    shadow_read = shadow is not None and shadow.reason is None
    if not shadow_read and lean_value is None:
        reasons = [f"shadow: {shadow.reason}" if shadow is not None else None,
                   f"lean: {lean_reason}" if lean_reason else None]
        return ImageReading(None, None, reason="; ".join(filter(None, reasons)) or "no cue was read")
    if not shadow_read:
        rise = default_roof_rise(half_span)
        return ImageReading(lean_value, lean_value + rise, lean_sigma, math.hypot(lean_sigma, max(rise / 2.0, 1.0)),
                            cues="lean")
    if lean_value is None:
        return shadow
    weights = np.array([1.0 / shadow.eave_sigma ** 2, 1.0 / lean_sigma ** 2])
    eave = float(weights @ [shadow.eave, lean_value] / weights.sum())
    eave_sigma = float(1.0 / math.sqrt(weights.sum()))
    rise_sigma = math.sqrt(max(shadow.top_sigma ** 2 - shadow.eave_sigma ** 2, 0.0))
    return replace(shadow, eave=eave, top=eave + shadow.top - shadow.eave, eave_sigma=eave_sigma,
                   top_sigma=math.hypot(eave_sigma, rise_sigma), cues=f"{shadow.cues}+lean")


METADATA_VIEW_AZIMUTH_KEYS = ("MEANSATAZ", "SATAZIMUTH", "SATELLITE_AZIMUTH", "VIEW_AZIMUTH")
METADATA_VIEW_ELEVATION_KEYS = ("MEANSATEL", "SATELEVATION", "SATELLITE_ELEVATION")  # the off-nadir: 90 less it
METADATA_OFF_NADIR_KEYS = ("MEANOFFNADIRVIEWANGLE", "OFFNADIRVIEWANGLE", "OFF_NADIR", "OFF_NADIR_ANGLE")


def metadata_view(metadata: dict | None) -> dict:
    """What an image's metadata (``engine.geo.orthophoto.Orthophoto.metadata``, e.g. a satellite's IMD) says of
    the view: ``azimuth_deg`` (from the ground to the camera) and ``off_nadir_deg``, None where it says nothing
    readable. The view's angle at the ground is 90 less the satellite's elevation; the satellite's own
    off-nadir angle, a little smaller on a round Earth, is taken where no elevation is told."""
    found = {"azimuth_deg": None, "off_nadir_deg": None}
    told_off_nadir = None
    for key, value in (metadata or {}).items():
        name = str(key).split(":")[-1].split(".")[-1].upper()
        try:
            angle = float(str(value).strip().strip('";').strip())
        except ValueError:
            continue
        if name in METADATA_VIEW_AZIMUTH_KEYS and 0.0 <= angle <= 360.0 and found["azimuth_deg"] is None:
            found["azimuth_deg"] = angle % 360.0
        elif name in METADATA_VIEW_ELEVATION_KEYS and 0.0 < angle <= 90.0 and found["off_nadir_deg"] is None:
            found["off_nadir_deg"] = 90.0 - angle
        elif name in METADATA_OFF_NADIR_KEYS and 0.0 <= angle < 90.0 and told_off_nadir is None:
            told_off_nadir = angle
    if found["off_nadir_deg"] is None:
        found["off_nadir_deg"] = told_off_nadir
    return found


def given_view(settings, metadata: dict | None = None) -> dict:
    """The view as the settings give it (``view_azimuth``, ``view_off_nadir``), else as the image's metadata
    tells it: ``azimuth_deg`` and ``off_nadir_deg`` (None where nothing gives them) and where each came from
    ("user" or "metadata")."""
    told = metadata_view(metadata)
    view = {}
    for part, given in (("azimuth", getattr(settings, "view_azimuth", None)),
                        ("off_nadir", getattr(settings, "view_off_nadir", None))):
        value, source = (given, "user") if given is not None else (told[f"{part}_deg"], "metadata")
        view.update({f"{part}_deg": value, f"{part}_from": source if value is not None else None})
    return view
