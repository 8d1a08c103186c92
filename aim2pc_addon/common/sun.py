"""The sun when the photo was taken, as the Reconstruct and Import City Block settings give it: the heights are
read from the shadows (engine.heights.shadows). 0 and -1 stand for "not known" because Blender's properties have
no None; ``given_sun_values`` turns them into the engine's None."""
from __future__ import annotations

from bpy.props import EnumProperty, FloatProperty, StringProperty

# The engine's height_correction (engine.settings.HEIGHT_CORRECTIONS; the engine is not imported when Blender
# starts): "none" by default, as the engine's, since the learned correction made real orthophotos' heights worse.
HEIGHT_CORRECTIONS = (
    ("none", "As read", "The shadow's heights as read"),
    ("learned", "Learned correction", "The shadow's heights moved by the correction of the reader's error trained "
                                      "on generated buildings (worse on real orthophotos so far)"),
)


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


def sun_date_property(image: str):
    return StringProperty(name="Sun Date", default="",
                          description=f"The day the {image} was taken, YYYY-MM-DD (empty: not known); without a "
                                      f"Sun Time, the time is the one at which the sun stood where the shadows "
                                      f"point, and so gives its elevation")


def sun_time_property():
    return StringProperty(name="Sun Time", default="",
                          description="The time of day on the Sun Date, HH:MM in UTC (or with its offset, "
                                      "10:30+02:00; empty: not known): the sun's azimuth and elevation from it and "
                                      "the place")


def height_correction_property():
    return EnumProperty(name="Height Correction", items=HEIGHT_CORRECTIONS, default="none",
                        description="The heights read from the shadows: as read, or moved by the learned "
                                    "correction")


def sun_when(date: str, time: str, elevation: float) -> "tuple[dict | None, str]":
    """The engine's ``sun_date`` or ``sun_time`` from the panel's Sun Date and Time, or None and one line naming
    the field to fix."""
    import datetime

    date, time = date.strip(), time.strip()
    if not date:
        return ({}, "") if not time else (None, "A Sun Time needs its Sun Date (YYYY-MM-DD)")
    try:
        datetime.date.fromisoformat(date)
    except ValueError:
        return None, f"Sun Date {date!r} is not a date: give it as YYYY-MM-DD, for example 2021-06-14"
    if not time:
        return {"sun_date": date}, ""
    try:
        datetime.time.fromisoformat(time)
    except ValueError:
        return None, f"Sun Time {time!r} is not a time of day: give it as HH:MM in UTC, for example 10:32"
    if elevation:
        return None, "Sun Elevation and Sun Time both give the sun's elevation: clear one of them"
    return {"sun_time": f"{date}T{time}"}, ""
