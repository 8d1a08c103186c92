"""The sun when the photo was taken, as the Reconstruct and Import City Block settings give it: the heights are
read from the shadows (engine.heights.shadows). 0 and -1 stand for "not known" because Blender's properties have
no None; ``given_sun_values`` turns them into the engine's None."""
from __future__ import annotations

from bpy.props import FloatProperty


def sun_elevation_property(image: str, heights_read: str):
    return FloatProperty(name="Sun Elevation", default=0.0, min=0.0, max=89.9,
                         description=f"The sun's height above the horizon in degrees when the {image} was taken: "
                                     f"{heights_read} (0: not known, the default heights)")


def sun_azimuth_property(image_up: str, solved_from: str):
    return FloatProperty(name="Sun Azimuth", default=-1.0, min=-1.0, max=360.0,
                         description=f"The sun's direction in degrees clockwise from north{image_up} (-1: solved "
                                     f"from {solved_from})")


def given_sun_values(elevation: float, azimuth: float) -> tuple[float | None, float | None]:
    """(elevation, azimuth) in degrees, None where the property says "not known"."""
    return (float(elevation) or None), (float(azimuth) if azimuth >= 0 else None)
