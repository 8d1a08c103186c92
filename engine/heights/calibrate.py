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


def building_elevation(rgb, mask, others, gsd: float, azimuth_deg: float, eave: float | None,
                       top: float | None) -> float | None:
    """The sun's elevation at which this building's shadow says its known eave (else its known top), degrees;
    None where no elevation of the sweep reads its shadow on both sides of that height."""
    known, part = (eave, "eave") if eave is not None else (top, "top")
    said = []
    for elevation in ELEVATIONS_DEG:
        reading = read_shadow(rgb, mask, gsd, Sun(azimuth_deg, float(elevation)), others)
        said.append(getattr(reading, part) if reading.reason is None else math.nan)
    said = np.asarray(said, dtype=float)
    # the reading grows with the elevation: the first crossing of the known height, between two readings
    for low in range(len(said) - 1):
        a, b = said[low] - known, said[low + 1] - known
        if math.isfinite(a) and math.isfinite(b) and a <= 0 <= b and b > a:
            share = -a / (b - a)
            return float(ELEVATIONS_DEG[low] + share * (ELEVATIONS_DEG[low + 1] - ELEVATIONS_DEG[low]))
    return None


def calibrate_elevation(azimuth_deg: float, buildings) -> tuple[float | None, dict]:
    """The sun's elevation from known buildings under a sun at ``azimuth_deg``: ``buildings`` are (rgb, mask,
    others, gsd, eave, top) of each, its shadow's window cut, in order (the first ``MOST_CALIBRATING`` read).
    Returns (degrees or None, facts for the record: the count, the spread, or why not)."""
    estimates = [building_elevation(*building[:4], azimuth_deg, *building[4:6])
                 for building in list(buildings)[:MOST_CALIBRATING]]
    found = np.array([value for value in estimates if value is not None])
    facts = {"known_buildings": len(estimates), "calibrating_buildings": int(len(found))}
    if len(found) < MIN_CALIBRATING:
        return None, {**facts, "why": f"the shadows of {len(found)} of {len(estimates)} known buildings meet their "
                                      f"heights (at least {MIN_CALIBRATING} needed to calibrate the sun)"}
    median = float(np.median(found))
    spread = 1.4826 * float(np.median(np.abs(found - median)))
    kept = found[np.abs(found - median) <= max(3.0 * spread, 2.5)]  # trimmed: a neighbour's shadow, a tree
    elevation = float(np.mean(kept))
    facts.update(calibrating_buildings=int(len(kept)), elevation_spread_deg=round(spread, 2))
    if spread > MAX_SPREAD_DEG:
        return None, {**facts, "why": f"the known buildings' shadows disagree on the sun's elevation (spread "
                                      f"{spread:.1f} deg, at most {MAX_SPREAD_DEG:g})"}
    return elevation, facts
