"""The sun's position from a date, time and place: NOAA's solar position algorithm (the formulas of NOAA's
Solar Calculator, after Meeus' "Astronomical Algorithms"; about 0.01 degree from 1800 to 2100), and the place
of an orthophoto from its CRS.

Azimuth clockwise from north, elevation above the horizon with the standard atmospheric refraction, degrees:
what ``engine.heights.shadows.Sun`` takes.
"""
from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

from ..errors import EngineError
from ..settings import parse_date, parse_time


def solar_position(when: datetime, latitude: float, longitude: float) -> tuple[float, float]:
    """(azimuth, elevation) in degrees of the sun seen from (latitude, longitude) in degrees (east positive)
    at ``when`` (a datetime; naive means UTC)."""
    if not (-90 <= latitude <= 90 and -180 <= longitude <= 360):
        raise EngineError(f"latitude {latitude} and longitude {longitude} must be degrees (-90..90, -180..180)")
    when = when.replace(tzinfo=timezone.utc) if when.tzinfo is None else when.astimezone(timezone.utc)
    day = (when - datetime(2000, 1, 1, 12, tzinfo=timezone.utc)).total_seconds() / 86400.0
    t = day / 36525.0  # Julian centuries from J2000.0
    rad, deg = math.radians, math.degrees
    mean_longitude = (280.46646 + t * (36000.76983 + t * 0.0003032)) % 360.0
    anomaly = rad(357.52911 + t * (35999.05029 - 0.0001537 * t))
    eccentricity = 0.016708634 - t * (0.000042037 + 0.0000001267 * t)
    centre = (math.sin(anomaly) * (1.914602 - t * (0.004817 + 0.000014 * t))
              + math.sin(2 * anomaly) * (0.019993 - 0.000101 * t) + math.sin(3 * anomaly) * 0.000289)
    node = rad(125.04 - 1934.136 * t)
    apparent = rad(mean_longitude + centre - 0.00569 - 0.00478 * math.sin(node))
    obliquity = rad(23 + (26 + (21.448 - t * (46.815 + t * (0.00059 - t * 0.001813))) / 60) / 60
                    + 0.00256 * math.cos(node))
    declination = math.asin(math.sin(obliquity) * math.sin(apparent))
    y = math.tan(obliquity / 2) ** 2
    l0 = rad(mean_longitude)
    equation_of_time = 4 * deg(y * math.sin(2 * l0) - 2 * eccentricity * math.sin(anomaly)
                               + 4 * eccentricity * y * math.sin(anomaly) * math.cos(2 * l0)
                               - 0.5 * y * y * math.sin(4 * l0) - 1.25 * eccentricity ** 2 * math.sin(2 * anomaly))
    minutes = when.hour * 60 + when.minute + when.second / 60 + when.microsecond / 6e7
    solar_minutes = (minutes + equation_of_time + 4 * longitude) % 1440
    hour_angle = rad(solar_minutes / 4 - 180)
    lat = rad(latitude)
    cos_zenith = math.sin(lat) * math.sin(declination) + math.cos(lat) * math.cos(declination) * math.cos(hour_angle)
    zenith = math.acos(max(-1.0, min(1.0, cos_zenith)))
    denominator = math.cos(lat) * math.sin(zenith)
    if abs(denominator) < 1e-12:  # the sun at the zenith, or a pole
        azimuth = 180.0
    else:
        ratio = max(-1.0, min(1.0, (math.sin(lat) * math.cos(zenith) - math.sin(declination)) / denominator))
        azimuth = (deg(math.acos(ratio)) + 180) % 360 if hour_angle > 0 else (540 - deg(math.acos(ratio))) % 360
    elevation = 90 - deg(zenith)
    return azimuth, elevation + refraction(elevation)


def date_sun(day, azimuth: float, latitude: float, longitude: float) -> tuple[float, datetime]:
    """(elevation in degrees, the time, UTC) of the sun on ``day`` (a date) when it stood at ``azimuth``
    (degrees clockwise from north) seen from (latitude, longitude): the daylight minute whose azimuth is
    nearest, refined to the second. EngineError where the sun never stands within a degree of that azimuth in
    daylight that day (a wrong date, or a shadow direction that is not the sun's)."""
    start = datetime(day.year, day.month, day.day, tzinfo=timezone.utc) - timedelta(hours=longitude / 15.0)

    def gap(when):  # degrees from the azimuth, or inf with the sun below the horizon
        sun_azimuth, elevation = solar_position(when, latitude, longitude)
        return abs((sun_azimuth - azimuth + 180.0) % 360.0 - 180.0) if elevation > 0 else math.inf

    minutes = [start + timedelta(minutes=minute) for minute in range(24 * 60)]
    best = min(minutes, key=gap)
    step = timedelta(seconds=30)
    while step >= timedelta(seconds=1):  # halve the step around the best
        best = min((best - step, best, best + step), key=gap)
        step /= 2
    if gap(best) > 1.0:
        raise EngineError(f"on --sun-date {day.isoformat()} the sun never stands at azimuth {azimuth:.1f} deg in "
                          f"daylight at latitude {latitude:.4f}, longitude {longitude:.4f}: check the date, or give "
                          f"--sun-azimuth")
    return solar_position(best, latitude, longitude)[1], best


def refraction(elevation: float) -> float:
    """Degrees the atmosphere lifts the sun at this true elevation (NOAA's approximation)."""
    if elevation > 85:
        return 0.0
    tangent = math.tan(math.radians(elevation))
    if elevation > 5:
        seconds = 58.1 / tangent - 0.07 / tangent ** 3 + 0.000086 / tangent ** 5
    elif elevation > -0.575:
        seconds = 1735 + elevation * (-518.2 + elevation * (103.4 + elevation * (-12.79 + elevation * 0.711)))
    else:
        seconds = -20.772 / tangent
    return seconds / 3600.0


# Where imagery products tell the sun of their acquisition, or its time: the last part of a metadata key
# (after a domain's "IMD:" or a sidecar's "IMAGE_1."), any case. Maxar's .IMD (meanSunAz, meanSunEl,
# firstLineTime), Airbus' DIM (SUN_AZIMUTH, SUN_ELEVATION), GDAL's IMAGERY domain (ACQUISITIONDATETIME, UTC).
# A TIFF's DateTime tag is when the file was written, not when the image was taken: it is not read.
METADATA_AZIMUTH_KEYS = ("MEANSUNAZ", "SUN_AZIMUTH", "SUNAZIMUTH")
METADATA_ELEVATION_KEYS = ("MEANSUNEL", "SUN_ELEVATION", "SUNELEVATION")
METADATA_TIME_KEYS = ("ACQUISITIONDATETIME", "ACQUISITION_DATETIME", "FIRSTLINETIME", "ACQUISITION_TIME")


def metadata_sun(metadata: dict | None) -> dict:
    """What an image's metadata (``engine.geo.orthophoto.Orthophoto.metadata``) says of the sun: its
    ``azimuth_deg`` and ``elevation_deg`` and the acquisition ``time`` (a datetime, UTC), each None where it
    says nothing readable (a value out of range is not taken)."""
    found = {"azimuth_deg": None, "elevation_deg": None, "time": None}
    for key, value in (metadata or {}).items():
        name = str(key).split(":")[-1].split(".")[-1].upper()
        text = str(value).strip().strip('";').strip()
        if name in METADATA_AZIMUTH_KEYS + METADATA_ELEVATION_KEYS:
            try:
                angle = float(text)
            except ValueError:
                continue
            if name in METADATA_AZIMUTH_KEYS and 0.0 <= angle <= 360.0 and found["azimuth_deg"] is None:
                found["azimuth_deg"] = angle % 360.0
            elif name in METADATA_ELEVATION_KEYS and 0.0 < angle < 90.0 and found["elevation_deg"] is None:
                found["elevation_deg"] = angle
        elif name in METADATA_TIME_KEYS and found["time"] is None:
            try:
                found["time"] = parse_time(text)
            except EngineError:
                continue
    return found


def crs_location(x: float, y: float, crs) -> tuple[float, float]:
    """(latitude, longitude) in degrees of the point (x, y) in ``crs`` (WKT, "EPSG:2154", ...)."""
    if crs is None:
        raise EngineError("the orthophoto has no CRS, so its place on Earth is unknown: give --latitude and "
                          "--longitude with --sun-time")
    from pyproj import CRS, Transformer

    transformer = Transformer.from_crs(CRS.from_user_input(crs), CRS.from_epsg(4326), always_xy=True)
    longitude, latitude = transformer.transform(x, y)
    return float(latitude), float(longitude)


def given_sun(settings, crs=None, centre=None, metadata: dict | None = None) -> dict:
    """The sun as the settings give it (``engine.settings.ImageHeights``), the rest as the image's ``metadata``
    tells it (``metadata_sun``): ``azimuth_deg`` and ``elevation_deg`` (None where nothing gives them) and where
    each came from, first found: "user" (the angle given), "time" (``sun_time``), "date" (``sun_date`` with
    the azimuth: :func:`dated_elevation`, also once the azimuth is solved), "metadata" (the angle told),
    "metadata time" (the acquisition time told). A time gives both angles from the solar position at
    ``settings.latitude/longitude``, else at ``centre`` (x, y) in ``crs``. ``settings.heights == "image"``
    with no elevation found is refused."""
    sun = {"azimuth_deg": settings.sun_azimuth, "azimuth_from": "user" if settings.sun_azimuth is not None else None,
           "elevation_deg": settings.sun_elevation,
           "elevation_from": "user" if settings.sun_elevation is not None else None}
    told = metadata_sun(metadata)

    def missing():
        return sun["azimuth_deg"] is None or sun["elevation_deg"] is None

    def fill(azimuth, elevation, source):
        for part, value in (("azimuth", azimuth), ("elevation", elevation)):
            if sun[f"{part}_deg"] is None and value is not None:
                sun.update({f"{part}_deg": value, f"{part}_from": source})

    def place():
        if settings.latitude is not None:
            return settings.latitude, settings.longitude
        if centre is not None and crs is not None:
            return crs_location(centre[0], centre[1], crs)
        return None

    if settings.sun_time is not None:
        where = place()
        if where is None:
            raise EngineError("--sun-time needs the image's place: the image is not georeferenced, so give "
                              "--latitude and --longitude")
        azimuth, elevation = solar_position(parse_time(settings.sun_time), *where)
        if elevation <= 0:
            raise EngineError(f"at --sun-time {settings.sun_time} the sun is below the horizon at latitude "
                              f"{where[0]:.4f}, longitude {where[1]:.4f}: check the time is UTC and the date")
        sun.update(latitude=where[0], longitude=where[1])
        fill(azimuth, elevation, "time")
    day = getattr(settings, "sun_date", None)  # a caller's settings may predate --sun-date
    if day is not None and missing():
        where = place()
        if where is None:
            raise EngineError("--sun-date needs the image's place: the image is not georeferenced, so give "
                              "--latitude and --longitude")
        sun.update(latitude=where[0], longitude=where[1], date=day)
        if sun["azimuth_deg"] is not None and sun["elevation_deg"] is None:
            dated_elevation(sun)
    fill(told["azimuth_deg"], told["elevation_deg"], "metadata")
    if missing() and told["time"] is not None and (where := place()) is not None:
        azimuth, elevation = solar_position(told["time"], *where)
        if elevation > 0:  # a night-time stamp is not the acquisition's: nothing is taken from it
            sun.update(latitude=where[0], longitude=where[1], acquired=told["time"].isoformat())
            fill(azimuth, elevation, "metadata time")
    check_image_heights(getattr(settings, "heights", None), sun)
    return sun


def dated_elevation(sun: dict) -> dict:
    """``sun`` (:func:`given_sun`'s, with a ``date`` and its azimuth known) given the elevation the date and the
    azimuth make (:func:`date_sun`), "from the date", and the ``time`` found."""
    elevation, when = date_sun(parse_date(sun["date"]), sun["azimuth_deg"], sun["latitude"], sun["longitude"])
    sun.update(elevation_deg=round(elevation, 2), elevation_from="date", time=when.isoformat())
    return sun


def check_image_heights(heights: str | None, sun: dict | None) -> None:
    """``--heights image`` is refused without the sun's elevation (shadows alone cannot tell it) or the date
    that gives it with the shadows' azimuth."""
    if heights == "image" and (sun or {}).get("elevation_deg") is None and (sun or {}).get("date") is None:
        raise EngineError("--heights image needs the sun's elevation: give --sun-elevation DEG, --sun-time or "
                          "--sun-date (with a georeferenced image, or --latitude and --longitude), or an image whose "
                          "metadata tells its sun or its acquisition time")
