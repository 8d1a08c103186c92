"""The sun from what the block knows: the buildings whose heights are known (the user's, ``--known-heights``,
the footprints' attributes, a surface model) against the lengths of their shadows.

A shadow's length in the image is fixed; the height the reader says it casts grows with the elevation assumed
(``engine.heights.shadows.read_shadow``: a height h throws its shadow h / tan(elevation) away). So each known
building is read under a sweep of elevations, and the elevation at which its reading meets its known height
is its own estimate of the sun; the block's is their median, with the spread and the count in the record.
The azimuth is the shadows' (``engine.heights.shadows.solve_sun_azimuth``), solved before: it needs no height.

``--known-heights FILE`` is a JSON object, building id -> ``{"eave_height": M, "top_height": M}`` (either may be
absent): :func:`read_known_heights`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import EngineError
from .shadows import Sun, read_shadow

KNOWN_KEYS = ("eave_height", "top_height")
ELEVATIONS_DEG = np.arange(15.0, 76.0, 2.5)  # the sweep each known building is read under
MIN_CALIBRATING = 3  # known buildings whose shadows must meet their heights for the block's elevation
MOST_CALIBRATING = 40  # known buildings read at most (the first ones): more add time, not accuracy
MAX_SPREAD_DEG = 8.0  # their estimates spread more (robust sigma) than this: the shadows do not agree


def read_known_heights(path) -> dict:
    """Building id -> (eave, top) in metres (None where not given) from a ``--known-heights`` file, or one
    EngineError naming the file, the building and the fix."""
    where = f"--known-heights {path}"
    try:
        given = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EngineError(f"{where}: no such file: give the JSON file of the buildings' known heights") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise EngineError(f"{where} is not readable JSON ({error}): give an object of building id -> "
                          f"{{\"eave_height\": M, \"top_height\": M}}") from None
    if not isinstance(given, dict):
        raise EngineError(f"{where} holds a JSON {type(given).__name__}, not an object of building id -> "
                          f"{{\"eave_height\": M, \"top_height\": M}}")
    known = {}
    for building, values in given.items():
        if not isinstance(values, dict) or set(values) - set(KNOWN_KEYS):
            extra = sorted(set(values) - set(KNOWN_KEYS)) if isinstance(values, dict) else None
            raise EngineError(f"{where}: building {building!r} " + (f"has unknown keys {extra}" if extra else
                              f"is {json.dumps(values)}") + ": give {\"eave_height\": M, \"top_height\": M} "
                              "(either may be absent)")
        heights = []
        for key in KNOWN_KEYS:
            value = values.get(key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not math.isfinite(value) or value <= 0):
                raise EngineError(f"{where}: building {building!r} {key} {value!r} must be a positive number of "
                                  f"metres")
            heights.append(None if value is None else float(value))
        eave, top = heights
        if eave is not None and top is not None and top < eave:
            raise EngineError(f"{where}: building {building!r} top_height {top:g} m is below its eave_height "
                              f"{eave:g} m: give top_height >= eave_height")
        if eave is not None or top is not None:
            known[str(building)] = (eave, top)
    return known


def solved_azimuth(given: dict, crops, masks, gsds) -> dict:
    """``given`` (``engine.heights.sun.given_sun``'s) with the azimuth solved from these buildings' shadows
    (crops, masks, GSDs: ``engine.heights.shadows.solve_sun_azimuth``) where it is not given, recorded as
    ``engine.heights.shadows.image_sun`` records it, and the elevation then from the date where one is given
    (``engine.heights.sun.dated_elevation``); with ``azimuth_why`` (and no azimuth) where the shadows agree on
    none."""
    from .shadows import MIN_AZIMUTH_SCORE, solve_sun_azimuth
    from .sun import dated_elevation

    given = dict(given)
    if given["azimuth_deg"] is None:
        try:
            fit = solve_sun_azimuth(crops, masks, gsds)
        except EngineError as error:
            return {**given, "azimuth_why": str(error)}
        given.update(azimuth_score=round(fit.score, 3), azimuth_buildings=fit.buildings)
        if fit.score < MIN_AZIMUTH_SCORE:
            return {**given, "azimuth_why": f"no shadow direction agrees across the buildings (score "
                                            f"{fit.score:.2f}, at least {MIN_AZIMUTH_SCORE}): give --sun-azimuth"}
        given.update(azimuth_deg=round(fit.azimuth_deg, 2), azimuth_from="image")
    if given.get("date") is not None and given["elevation_deg"] is None:
        given = dated_elevation(given)
    return given


def shadow_sweep(rgb, mask, others, gsd: float, azimuth_deg: float) -> np.ndarray:
    """What this building's shadow says under each elevation of ``ELEVATIONS_DEG``: (elevations, 2) of the
    eave and top read, NaN where the shadow is not read."""
    sweep = []
    for elevation in ELEVATIONS_DEG:
        reading = read_shadow(rgb, mask, gsd, Sun(azimuth_deg, float(elevation)), others)
        sweep.append((reading.eave, reading.top) if reading.reason is None else (math.nan, math.nan))
    return np.asarray(sweep, dtype=float)


def crossing(sweep: np.ndarray, eave: float | None, top: float | None) -> float | None:
    """The elevation (degrees) at which the ``sweep`` reads the known eave (else the known top): the first
    crossing between two readings (a reading grows with the elevation); None where there is none."""
    known, part = (eave, 0) if eave is not None else (top, 1)
    said = sweep[:, part] - known
    for low in range(len(said) - 1):
        a, b = said[low], said[low + 1]
        if math.isfinite(a) and math.isfinite(b) and a <= 0 <= b and b > a:
            return float(ELEVATIONS_DEG[low] + -a / (b - a) * (ELEVATIONS_DEG[low + 1] - ELEVATIONS_DEG[low]))
    return None


def read_at(sweep: np.ndarray, elevation: float, part: int) -> float:
    """The eave (``part`` 0) or top (1) the ``sweep`` reads at this elevation (interpolated; NaN where not
    read)."""
    return float(np.interp(elevation, ELEVATIONS_DEG, sweep[:, part]))


def robust_elevation(found) -> tuple[float, float, int]:
    """(trimmed mean, robust spread, how many kept) of the buildings' elevations: a neighbour's shadow or a
    tree under one of them is left out."""
    found = np.asarray(found, dtype=float)
    median = float(np.median(found))
    spread = 1.4826 * float(np.median(np.abs(found - median)))
    kept = found[np.abs(found - median) <= max(3.0 * spread, 2.5)]
    return float(np.mean(kept)), spread, int(len(kept))


def calibrate_elevation(azimuth_deg: float, buildings) -> tuple[float | None, dict]:
    """The sun's elevation from known buildings under a sun at ``azimuth_deg``: ``buildings`` are (rgb, mask,
    others, gsd, eave, top, fallback) of each, its shadow's window cut, in order (the first
    ``MOST_CALIBRATING`` read); ``eave`` None where only its top is known; ``fallback``: the (eave, top) it
    would get from the other known buildings were it unknown (``engine.heights.neighbours``). Returns (degrees
    or None, facts for the record: the count, the spread, or why not).

    Each known building is also left out in turn and read under the sun the others calibrate: where these
    readings miss the known heights (the eave where it is known, else the top) by no less (RMSE) than the
    fallbacks do, the image reads this block worse than its known buildings tell, and no sun is given (the
    record says both figures)."""
    buildings = list(buildings)[:MOST_CALIBRATING]
    sweeps = [shadow_sweep(*building[:4], azimuth_deg) for building in buildings]
    elevations = [crossing(sweep, *building[4:6]) for sweep, building in zip(sweeps, buildings)]
    found = [value for value in elevations if value is not None]
    facts = {"known_buildings": len(buildings), "calibrating_buildings": len(found)}
    if len(found) < MIN_CALIBRATING:
        return None, {**facts, "why": f"the shadows of {len(found)} of {len(buildings)} known buildings meet their "
                                      f"heights (at least {MIN_CALIBRATING} needed to calibrate the sun)"}
    elevation, spread, kept = robust_elevation(found)
    facts.update(calibrating_buildings=kept, elevation_spread_deg=round(spread, 2))
    if spread > MAX_SPREAD_DEG:
        return None, {**facts, "why": f"the known buildings' shadows disagree on the sun's elevation (spread "
                                      f"{spread:.1f} deg, at most {MAX_SPREAD_DEG:g})"}
    image_errors, fallback_errors = [], []
    for left_out, (sweep, building) in enumerate(zip(sweeps, buildings)):
        part = 0 if building[4] is not None else 1
        known, fallback = building[4 + part], building[6][part]
        others = [value for at, value in enumerate(elevations) if value is not None and at != left_out]
        # the others calibrate as the block does: with fewer than MIN_CALIBRATING, no sun, the fallback
        read = read_at(sweep, robust_elevation(others)[0], part) if len(others) >= MIN_CALIBRATING else math.nan
        image_errors.append((read if math.isfinite(read) else fallback) - known)
        fallback_errors.append(fallback - known)
    image_rmse = math.sqrt(float(np.mean(np.square(image_errors))))
    fallback_rmse = math.sqrt(float(np.mean(np.square(fallback_errors))))
    facts.update(left_out_rmse_m=round(image_rmse, 2), left_out_fallback_rmse_m=round(fallback_rmse, 2))
    if image_rmse >= fallback_rmse:
        return None, {**facts, "why": f"each known building read from the image under the sun the others calibrate "
                                      f"misses its height by {image_rmse:.1f} m (RMSE), more than their neighbours' "
                                      f"heights do ({fallback_rmse:.1f} m): the image is not read"}
    return elevation, facts
