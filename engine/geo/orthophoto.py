"""Georeferenced orthophotos: a GeoTIFF (rasterio), or a PNG/JPEG with a world file and an optional .prj.

Images come as satellite and aerial products do: 8- or 16-bit, 1, 3 or 4
bands; ``engine.core.imaging.to_rgb8`` turns them into the 8-bit RGB the network
takes, by the rule every image reader of the engine shares (its docstring).

The transform is GDAL's affine ``(a, b, c, d, e, f)``: x = c + a * col + b * row,
y = f + d * col + e * row, with (col, row) at the top-left corner of a pixel.
A world file gives the centre of the top-left pixel instead, so it is moved by
half a pixel when read. Only north-up images (b = d = 0) are taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError
from ..core.imaging import check_pixel_budget, header_size, read_pixels, to_rgb8

WORLD_FILE_SUFFIXES = {".png": (".pgw", ".pngw"), ".jpg": (".jgw", ".jpgw"), ".jpeg": (".jgw", ".jpegw"),
                       ".tif": (".tfw", ".tifw"), ".tiff": (".tfw", ".tiffw")}


@dataclass
class Orthophoto:
    rgb: np.ndarray  # (H, W, 3) uint8
    transform: tuple  # GDAL affine (a, b, c, d, e, f), pixel corners
    crs: str | None  # WKT, or None when a world file came without a .prj
    path: str
    # GDAL's metadata of a GeoTIFF (its default, IMAGERY and IMD domains, "DOMAIN:KEY" but the default's;
    # GDAL fills the last two from a satellite product's sidecar files): where the acquisition's sun or time
    # may be told (engine.heights.sun.metadata_sun). Empty for an image with a world file.
    metadata: dict = field(default_factory=dict)
    valid: np.ndarray | None = None  # (H, W) bool: where the image holds data (not nodata, NaN, transparent); None: all

    @property
    def gsd(self) -> float:
        """Metres per pixel (the CRS's units are checked to be metres by :func:`read_orthophoto`)."""
        return float(abs(self.transform[0]))

    @property
    def bounds(self) -> tuple:
        """(left, bottom, right, top) in CRS coordinates."""
        a, _, c, _, e, f = self.transform
        height, width = self.rgb.shape[:2]
        xs, ys = (c, c + a * width), (f, f + e * height)
        return min(xs), min(ys), max(xs), max(ys)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """CRS coordinates (N, 2) -> continuous (col, row), pixel edges at integers."""
        a, _, c, _, e, f = self.transform
        xy = np.asarray(xy, dtype=np.float64)
        return np.column_stack([(xy[:, 0] - c) / a, (xy[:, 1] - f) / e])


class NotFiniteGeoreference(EngineError):
    """A transform holding NaN or infinity: refused wherever a georeference is optional too (never ignored)."""


def check_crs(crs: str | None, path) -> None:
    if crs is None:
        return
    from pyproj import CRS

    parsed = CRS.from_user_input(crs)
    if parsed.is_geographic:
        raise EngineError(f"orthophoto {path} is in geographic coordinates ({parsed.name}): warp it to a projected "
                          f"CRS in metres (e.g. its UTM zone: gdalwarp -t_srs EPSG:326xx)")
    unit = parsed.axis_info[0].unit_name if parsed.axis_info else "metre"
    if unit not in ("metre", "meter"):
        raise EngineError(f"orthophoto {path} is in a CRS measured in {unit} ({parsed.name}): warp it to one in "
                          f"metres")


def check_north_up(transform, path) -> None:
    if not all(math.isfinite(value) for value in transform):
        raise NotFiniteGeoreference(f"orthophoto {path} has a georeference that is not finite ({', '.join(map(str, transform))}"
                          f"): fix its transform or its world file")
    a, b, _, d, e, _ = transform
    if b != 0 or d != 0:
        raise EngineError(f"orthophoto {path} is rotated in its georeference: warp it north-up first (gdalwarp)")
    if not (a > 0 and e < 0):
        raise EngineError(f"orthophoto {path} has an unusual pixel size ({a}, {e}): expected x growing right and "
                          f"y growing up")


def world_file(path: Path) -> Path | None:
    candidates = [*WORLD_FILE_SUFFIXES.get(path.suffix.lower(), ()), ".wld"]
    for suffix in candidates:
        for name in (path.with_suffix(suffix), path.with_suffix(suffix.upper())):
            if name.is_file():
                return name
    return None


def read_world_file(path: Path) -> tuple:
    try:
        a, d, b, e, c, f = (float(line) for line in path.read_text().split())
    except ValueError:
        raise EngineError(f"world file {path} is not six numbers, one a line") from None
    # The world file names the centre of the top-left pixel; the transform its corner.
    return a, b, c - a / 2.0 - b / 2.0, d, e, f - d / 2.0 - e / 2.0


@dataclass
class OrthophotoHeader:
    """Where an orthophoto lies and its size, read from its headers alone (none of its pixels)."""

    transform: tuple  # GDAL affine (a, b, c, d, e, f), pixel corners
    crs: str | None
    width: int
    height: int
    geotiff: bool  # the georeference is the GeoTIFF's own (no world file beside it)

    @property
    def gsd(self) -> float:
        return float(abs(self.transform[0]))


def read_orthophoto_header(path) -> OrthophotoHeader:
    """The orthophoto's georeference and size, checked as :func:`read_orthophoto` checks them, without reading
    its pixels (the add-on's panel asks on every redraw)."""
    path = Path(path)
    if not path.is_file():
        raise EngineError(f"orthophoto not found: {path} (give a GeoTIFF, or a PNG/JPEG with its world file)")
    world = world_file(path)
    tiff = path.suffix.lower() in (".tif", ".tiff")
    if tiff:
        import rasterio
        from rasterio.errors import RasterioError

        try:
            with rasterio.open(path) as source:
                transform = tuple(source.transform)[:6]
                crs = source.crs.to_wkt() if source.crs else None
                georeferenced = source.crs is not None or not source.transform.is_identity
                width, height = source.width, source.height
        except RasterioError as error:
            raise EngineError(f"cannot read orthophoto {path}: {error}") from None
        if world is None:
            if not georeferenced:
                raise EngineError(f"orthophoto {path} has no georeference: give a GeoTIFF with its transform and "
                                  f"CRS, or a world file (.tfw) beside it")
            check_north_up(transform, path)
            check_crs(crs, path)
            return OrthophotoHeader(transform, crs, width, height, geotiff=True)
    if world is None:
        names = "/".join([*WORLD_FILE_SUFFIXES.get(path.suffix.lower(), ()), ".wld"])
        raise EngineError(f"orthophoto {path} has no georeference: give a GeoTIFF, or put a world file ({names}) "
                          f"beside it")
    if not tiff:
        size = header_size(path)
        if size is None:
            raise EngineError(f"cannot read orthophoto {path}: not a readable PNG, JPEG or TIFF")
        width, height = size
    transform = read_world_file(world)
    prj = next((p for p in (path.with_suffix(".prj"), path.with_suffix(".PRJ")) if p.is_file()), None)
    crs = None
    if prj is not None:
        from pyproj import CRS
        from pyproj.exceptions import CRSError

        try:
            crs = CRS.from_user_input(prj.read_text().strip()).to_wkt()
        except CRSError as error:
            raise EngineError(f"cannot read the CRS in {prj}: {error}") from None
    check_north_up(transform, path)
    check_crs(crs, path)
    return OrthophotoHeader(transform, crs, width, height, geotiff=False)


def read_orthophoto(path) -> Orthophoto:
    """The image as 8-bit RGB with its transform and CRS, or one EngineError naming the file and the fix; an
    image over the pixel budget (engine.core.imaging.check_pixel_budget) is refused from its header."""
    path = Path(path)
    header = read_orthophoto_header(path)
    check_pixel_budget(header.width, header.height, "orthophoto", path)
    if header.geotiff:
        return read_geotiff(path, header)
    pixels = read_pixels(path, cv2.IMREAD_UNCHANGED, "orthophoto", "give a GeoTIFF, or a PNG/JPEG with its world file",
                         "not a readable PNG, JPEG or TIFF")
    if pixels.ndim == 2:
        bands = pixels[None]
    else:
        order = [2, 1, 0, 3][:pixels.shape[2]] if pixels.shape[2] >= 3 else list(range(pixels.shape[2]))
        bands = np.moveaxis(pixels[..., order], -1, 0)  # OpenCV's BGR(A) -> RGB(A)
    valid = bands[3] > 0 if bands.shape[0] == 4 else None
    return Orthophoto(rgb=to_rgb8(bands, valid), transform=header.transform, crs=header.crs,
                      path=str(path), valid=where_data(valid))


def read_geotiff(path: Path, header: OrthophotoHeader) -> Orthophoto:
    import rasterio
    from rasterio.errors import RasterioError

    try:
        with rasterio.open(path) as source:
            bands = source.read()
            metadata = dict(source.tags())
            for domain in ("IMAGERY", "IMD"):
                metadata.update({f"{domain}:{key}": value for key, value in source.tags(ns=domain).items()})
            valid = None
            if source.nodata is not None:
                valid = np.all(bands != source.nodata, axis=0)
            elif source.count == 4:
                valid = bands[3] > 0
    except RasterioError as error:
        raise EngineError(f"cannot read orthophoto {path}: {error}") from None
    if bands.dtype.kind == "f":  # NaN and infinity are float no-data (to_rgb8 leaves them out of its stretch)
        finite = np.isfinite(bands).all(axis=0)
        valid = finite if valid is None else valid & finite
    return Orthophoto(rgb=to_rgb8(bands, valid), transform=header.transform, crs=header.crs,
                      path=str(path), metadata=metadata, valid=where_data(valid))


def where_data(valid: np.ndarray | None) -> np.ndarray | None:
    """An Orthophoto's ``valid``: None where every pixel holds data (nothing kept for the common image)."""
    return None if valid is None or valid.all() else valid


def write_geotiff(path, rgb: np.ndarray, transform, crs, tags: dict | None = None) -> None:
    """An RGB (or (H, W) / (B, H, W)) array as a GeoTIFF, atomically, with GDAL metadata ``tags`` (examples and
    tests make inputs with it)."""
    import rasterio
    from affine import Affine

    from ..core.files import atomic_path

    bands = rgb[None] if rgb.ndim == 2 else (np.moveaxis(rgb, -1, 0) if rgb.shape[-1] in (3, 4) else rgb)
    with atomic_path(path) as temporary:
        with rasterio.open(temporary, "w", driver="GTiff", width=bands.shape[2], height=bands.shape[1],
                           count=bands.shape[0], dtype=bands.dtype, crs=crs, transform=Affine(*transform),
                           compress="deflate") as target:
            target.write(bands)
            if tags:
                target.update_tags(**tags)
