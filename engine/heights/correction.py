"""A learned correction of the shadow reader's heights: what its reading and the crop show of its error.

The geometric reader (``engine.heights.shadows.read_shadow``) is right to half a metre for most buildings and
metres off for a minority: a flat roof given the default's rise (a shadow cannot tell a flat roof from a roof
less steep than the sun), a mansard's break taken for its eave, a shed's high wall. A small network learns
the reader's error, true minus read, of the eave and of the top, from :data:`FEATURES`: the reading's own
figures, the roof's shading as seen, the pitch and rise that its faces' shading shows under the sun
(``engine.heights.rise``, the roof network telling the faces), the footprint's size and shape and the sun's
elevation; none that depends on the pixel size, so that a building is corrected alike at any zoom.

Trained on generated buildings only (``bench/experiments/height_correction.py``, which writes the shipped
pipeline's ``engine/models/aim2pc/height_correction.pt``: five MLPs of 2 x 64, their mean): the Blender
generator's roofs, materials and eaves of 3 to 20 m; measured there ([docs/results.md], heights), not on real
imagery. The checkpoint is data (tensors and lists), loaded with ``weights_only=True``.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError


def __getattr__(name: str) -> Path:
    """``DEFAULT_CHECKPOINT``: the shipped pipeline's height correction, as its index names it
    (``engine.nets.checkpoints``; a path, read when asked for)."""
    if name != "DEFAULT_CHECKPOINT":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from ..nets.checkpoints import read_index

    return read_index().file("height_correction")


# None depends on the pixel size (the GSD, a count of rays, the reading's pixel-bound uncertainty): the same
# building at another zoom is corrected alike.
FEATURES = ("eave", "top", "slope_deg", "cue_shadow", "shading_spread", "roof_brightness", "area_m2", "half_span_m",
            "rectangularity", "sun_elevation_deg", "default_rise", "shading_pitch_deg", "shading_rise_m",
            "shading_contrast", "sloped_share")
FEATURE_GSD_M = 0.5  # the crop's features are measured at this pixel size: the coarsest users bring
HIDDEN = 64
# Inputs are standardised by the training set's mean and spread and held within this many spreads (training);
# a reading with any feature beyond them is outside what was learned and is left uncorrected (apply).
INPUT_CLIP = 4.0
MIN_EAVE_M = 1.0  # a corrected eave is never put below this


def correction_features(reading, rgb, mask, gsd: float, sun_elevation_deg: float, rise) -> np.ndarray:
    """:data:`FEATURES` of a read shadow (an ``engine.heights.rule.ImageReading``), its crop (RGB, the footprint's mask at its resolution,
    metres per pixel) and the roof's ``engine.heights.rise.RiseReading``, as the network takes them: the crop's
    measured at ``FEATURE_GSD_M`` (brought there where finer), so that they are the same at any zoom users
    bring."""
    from .rule import default_roof_rise, roof_half_span
    from .shadows import coarsened, luminance

    rgb, mask, gsd, _ = coarsened(np.asarray(rgb)[..., :3], np.asarray(mask).astype(bool), gsd, FEATURE_GSD_M)
    if mask.sum() < 4:
        mask = np.zeros_like(mask)
        mask[mask.shape[0] // 2, mask.shape[1] // 2] = True
    half_span = roof_half_span(mask, gsd)
    area = float(mask.sum()) * gsd * gsd
    rows, cols = np.nonzero(mask)
    (_, _), (width, height), _ = cv2.minAreaRect(np.column_stack([cols, rows]).astype(np.float32))
    lum = luminance(rgb)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # one pixel in from the outline
    roof = lum[inner] if inner.sum() >= 4 else lum[mask]
    q1, median, q3 = np.percentile(roof, [25, 50, 75])
    ground = lum[~mask] if (~mask).any() else lum.ravel()
    values = {"eave": reading.eave, "top": reading.top,
              "slope_deg": reading.slope_deg or 0.0, "cue_shadow": float(reading.top_cue == "shadow"),
              "shading_spread": float((q3 - q1) / max(median, 1.0)),
              "roof_brightness": float(median / max(np.percentile(ground, 75), 1.0)),
              "area_m2": math.log(area), "half_span_m": half_span,
              "rectangularity": float(mask.sum()) / max((width + 1) * (height + 1), 1.0),
              "sun_elevation_deg": float(sun_elevation_deg), "default_rise": default_roof_rise(half_span),
              "shading_pitch_deg": rise.pitch_deg or 0.0,
              "shading_rise_m": rise.rise_m or 0.0, "shading_contrast": rise.contrast, "sloped_share": rise.sloped_share}
    return np.array([values[name] for name in FEATURES], dtype=np.float64)


def standardised(features, mean, scale) -> np.ndarray:
    return np.clip((np.atleast_2d(features) - mean) / scale, -INPUT_CLIP, INPUT_CLIP)


def networks(members: int, inputs: int = len(FEATURES)):
    import torch

    return [torch.nn.Sequential(torch.nn.Linear(inputs, HIDDEN), torch.nn.SiLU(),
                                torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.SiLU(), torch.nn.Linear(HIDDEN, 2))
            for _ in range(members)]


class HeightCorrection:
    """The shipped (or a given) correction: :meth:`error` of readings, :meth:`apply` to one. ``checkpoint``:
    its file (None: the shipped pipeline's, its sha256 checked against the pipeline's index)."""

    def __init__(self, checkpoint=None):
        import torch

        if checkpoint is None:
            from ..nets.checkpoints import shipped

            checkpoint = shipped("height_correction")
        path = Path(checkpoint)
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, ValueError) as error:
            raise EngineError(f"cannot read the height correction {path}: {error}; use --height-correction none "
                              f"or restore the file") from None
        if list(data.get("features", [])) != list(FEATURES):
            raise EngineError(f"the height correction {path} was trained on other features: retrain it with "
                              f"bench/experiments/height_correction.py --write")
        self.mean, self.scale = data["mean"].double().numpy(), data["scale"].double().numpy()
        self.members = networks(len(data["members"]))
        for network, state in zip(self.members, data["members"]):
            network.load_state_dict(state)
            network.eval()
        self.trained_on = data.get("trained_on")
        self.extra = {key: value for key, value in data.items() if key not in ("features", "mean", "scale", "members")}

    def member_errors(self, features: np.ndarray) -> np.ndarray:
        """Each member's expected error of the reader (true minus read; eave, top in metres) for rows of
        :data:`FEATURES`: (members, rows, 2)."""
        import torch

        inputs = torch.tensor(standardised(features, self.mean, self.scale), dtype=torch.float32)
        with torch.no_grad():
            return np.stack([network(inputs).numpy() for network in self.members]).astype(np.float64)

    def error(self, features: np.ndarray) -> np.ndarray:
        """The reader's expected error (true minus read; eave, top in metres): the members' mean."""
        return self.member_errors(features).mean(axis=0)

    def within_training(self, features: np.ndarray) -> bool:
        """Whether every feature lies within ``INPUT_CLIP`` spreads of the training set's mean."""
        return bool((np.abs((np.asarray(features) - self.mean) / self.scale) <= INPUT_CLIP).all())

    def apply(self, reading, rgb, mask, gsd: float, sun, roofnet=None, lean_m=None, roof_fields=None):
        """A read shadow (``ImageReading``) with its eave and top corrected (``cues`` say so, and ``shading_pitch_deg``
        where the roof's shading was read, by ``roofnet``); others as they are.
        ``sun``: the ``engine.heights.shadows.Sun`` it was read under; ``lean_m``: off nadir, the roof's offset
        from the footprint (east, north metres): the roof's features (its shading among them) are read on the
        footprint moved by it, where the view shows the roof. ``roof_fields``: the roof network's reading of the
        building made already (``engine.heights.rise.fields_from_reading``), used where the roof is on its
        footprint (no lean); else ``roofnet`` reads it. Only inside its training range (:meth:`within_training`;
        outside, the reading as it is); the members' disagreement is added to the sigmas."""
        from .rise import read_roof_rise

        if reading is None or reading.reason is not None:
            return reading
        if lean_m is not None:  # the network must see the roof where the view puts it, off the footprint
            from .lean import leaning_roof

            mask, roof_fields = leaning_roof(mask, lean_m, gsd), None
        rise = read_roof_rise(rgb, mask, gsd, sun, roofnet, roof_fields)
        features = correction_features(reading, rgb, mask, gsd, sun.elevation_deg, rise)
        if not self.within_training(features):
            return reading
        members = self.member_errors(features)[:, 0]
        delta, spread = members.mean(axis=0), members.std(axis=0)
        eave = max(reading.eave + float(delta[0]), MIN_EAVE_M)
        cues = reading.cues + ("+shading" if rise.pitch_deg is not None else "") + "+correction"
        return replace(reading, eave=eave, top=max(reading.top + float(delta[1]), eave), cues=cues,
                       shading_pitch_deg=rise.pitch_deg, eave_sigma=math.hypot(reading.eave_sigma, spread[0]),
                       top_sigma=math.hypot(reading.top_sigma, spread[1]))
