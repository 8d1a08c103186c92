"""How the add-on words a failure: an engine error is its own one line, naming the panel field to change.

bpy-free and engine-free (the engine imports torch): engine errors are recognised by their class names.
"""
from __future__ import annotations

import re

# The engine's setting names (engine.errors.SettingError.setting) -> the panel fields that set them.
FIELD_LABELS = {
    "image": "Aerial Image",
    "mask": "Building Mask",
    "points": "Points",
    "gsd": "Metres per Pixel",
    "steps": "Sampler Steps",
    "seed": "Seed",
    "device": "Device",
    "checkpoint": "Checkpoint",
    "eave_height": "Eave Height",
    "ridge_height": "Ridge Height",
    "storeys": "Storeys",
    "sun_elevation": "Sun Elevation",
    "sun_azimuth": "Sun Azimuth",
    "sun_date": "Sun Date",
    "sun_time": "Sun Time",
    "height_correction": "Height Correction",
    "ndsm": "Surface Model",
    "dsm": "Surface Model",
    "lidar": "Surface Model",
    "dtm": "Terrain",
}
# The engine's command-line flags in its messages (and the buildings' reasons) -> what the panel calls them.
FLAG_WORDS = {
    "--eave-height": "Eave Height", "--ridge-height": "Ridge Height", "--storeys": "Storeys",
    "--sun-elevation": "Sun Elevation", "--sun-azimuth": "Sun Azimuth", "--sun-date": "Sun Date",
    "--sun-time": "Sun Date and Sun Time", "--height-correction": "Height Correction", "--ndsm": "the Surface Model", "--dsm": "the Surface Model",
    "--lidar": "the Surface Model", "--dtm": "the Terrain", "--known-heights": "the selected buildings' heights",
    "--view-azimuth": "the view's azimuth", "--view-off-nadir": "the view's off-nadir angle",
    "--latitude": "the place", "--longitude": "the place", "--checkpoint": "Checkpoint",
}
# Readings the engine words for its records, said as the panel says them.
READING_WORDS = (
    (re.compile(r"(surface model: )?the (nDSM|DSM|LiDAR cloud) covers 0% of the footprint \(at least \d+% "
                r"needed\)"), "the surface model does not cover this building"),
    (re.compile(r"(surface model: )?the (nDSM|DSM|LiDAR cloud) covers (\d+%) of the footprint \(at least "
                r"(\d+%) needed\)"), r"the surface model covers \3 of this building (\4 needed)"),
)
FLAG = re.compile(r"--[a-z][a-z-]*( (DEG|FILE|M|ISO|DATE))?")


def is_engine_error(error: BaseException) -> bool:
    """An EngineError or a subclass of it (SettingError): a message meant for the user as it is."""
    return any(cls.__name__ == "EngineError" for cls in type(error).__mro__)


def error_text(error: BaseException) -> str:
    """One line for the panel and the Info log; an engine error about a setting names its panel field."""
    if is_engine_error(error):
        label = FIELD_LABELS.get(getattr(error, "setting", None))
        if label and hasattr(error, "named"):  # a SettingError: its problem after the panel field's name
            return panel_words(error.named(label))
        return f"{panel_words(str(error))} (set {label} in the panel)" if label else panel_words(str(error))
    if isinstance(error, ImportError):
        return str(error)
    return f"{type(error).__name__}: {error} (details in the system console)"


def panel_words(text: str) -> str:
    """An engine message or a building's reason with its command-line flags as the panel's fields."""
    for pattern, words in READING_WORDS:
        text = pattern.sub(words, text)
    return FLAG.sub(lambda found: FLAG_WORDS.get(found.group(0).split()[0], found.group(0)), text)
