"""How the add-on words a failure: an engine error is its own one line, naming the panel field to change.

bpy-free and engine-free (the engine imports torch): engine errors are recognised by their class names.
"""
from __future__ import annotations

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
}


def is_engine_error(error: BaseException) -> bool:
    """An EngineError or a subclass of it (SettingError): a message meant for the user as it is."""
    return any(cls.__name__ == "EngineError" for cls in type(error).__mro__)


def error_text(error: BaseException) -> str:
    """One line for the panel and the Info log; an engine error about a setting names its panel field."""
    if is_engine_error(error):
        label = FIELD_LABELS.get(getattr(error, "setting", None))
        return f"{error} (set {label} in the panel)" if label else str(error)
    if isinstance(error, ImportError):
        return str(error)
    return f"{type(error).__name__}: {error} (details in the system console)"
