"""Heights from a surface model: each building's eave, top and ground altitude from an nDSM, a DSM and a DTM, or
a LiDAR cloud, inside its footprint.

A model is opened once per run (:func:`open_surface_model`) in the orthophoto's CRS and read per building
(:meth:`SurfaceModel.read`, a ``engine.heights.rule.SurfaceReading``):

- ``ndsm``: one raster of heights above the ground (no ground altitude, so no ``base_altitude``);
- ``dsm`` + ``dtm``: the surface's and the ground's altitudes; heights are their difference on the DSM's
  grid, the ground altitude the DTM's median under the footprint;
- ``lidar``: a LAS/LAZ cloud, classified (ground 2, building 6) or not. Its ground (class 2, or for a cloud
  without ground points the lowest returns that a morphological opening keeps: :func:`ground_cells`) is
  gridded at ``GROUND_CELL_M`` and interpolated under the buildings; a building's heights are its points'
  altitudes above that ground: its class-6 points, or every point but ground, vegetation, water and noise
  where class 6 covers too little of it.

Rasters are read in windows around each footprint (a country-sized raster is never loaded whole), their
nodata respected; a raster in another CRS is warped to the orthophoto's on the fly (``WarpedVRT``, nearest
cell for the surface so roofs and ground do not blend, bilinear for the ground). A LiDAR cloud is read in
chunks, keeping the points over the block only.

Per building: ``top`` is a high percentile of its roof's heights (a chimney, an antenna or an overhanging
tree's few cells do not make it); ``eave`` a percentile of the roof within ``EAVE_BAND_M`` of the outline (the
roof's lowest band): of a cloud's points, ``TOP_PERCENTILE`` and ``EAVE_PERCENTILE``; of a raster's cells, lower
ones (``CELL_PERCENTILES``), since a DSM cell holds its highest return, so its heights sit above its points';
each sigma the spread (1.4826 x MAD) of the values it came from, at least
``SIGMA_FLOOR_M``. Heights below ``ROOF_FLOOR_M`` are ground seen inside an offset footprint, not roof. With
the orthophoto, the samples its pixels show green (:func:`vegetation_at`: a tree over the roof, which an nDSM,
a DSM or an unclassified cloud cannot tell from roof by its height) are left out, unless they are most of the
roof (a green roof). A
footprint the model covers on less than ``MIN_COVERAGE`` of its area, or where it shows no roof, gets a
reading with the reason, and the rule falls to its next source.

Where the model is dense enough (data in ``MIN_ROOF_COVERAGE`` of the footprint's cells, a cloud gridded at
``ROOF_CELL_M`` with each cell's highest point, as a DSM is), its roof shapes the building too
(:meth:`SurfaceModel.roof_raster`: the roof's height per orthophoto pixel): the cells it shows no roof in (no
data, green, ground) filled from the nearest roof cell, a median over ``ROOF_MEDIAN_CELLS`` cells so that a
chimney or an antenna does not rise, and nothing above the reading's top. Below that coverage (a thin LAZ), the
image's roof is kept, on the model's eave and top.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import EngineError
from ..geo.footprints import rasterise
from .rule import SurfaceReading

# Chosen on ../shared/realworld (bench/results/real_heights.py prints each choice's RMSE against the LiDAR truth,
# itself the p95 and the band's median of the class-6 points): top p90/p95/p98 of the nDSM's cells 0.14/0.35/1.06 m,
# eave p25/p50 0.45/0.83 m; of the LAZ's points top p95, eave p50 (docs/results.md).
TOP_PERCENTILE = 95.0  # of a cloud's points
EAVE_BAND_M = 1.0  # the roof's lowest band: within this of the outline
EAVE_PERCENTILE = 50.0  # of the band's points
CELL_PERCENTILES = (90.0, 25.0)  # the top's and the eave's, of a raster's cells
ROOF_FLOOR_M = 1.0  # heights below are the ground (or a footprint's offset edge), not roof
MIN_COVERAGE = 0.5  # share of the footprint the model must cover with data for its heights to be used
SIGMA_FLOOR_M = 0.1  # LiDAR HD's stated vertical accuracy: no reading is surer than this
# Vegetation in the orthophoto: excess green 2g - r - b of the chromatic coordinates (Woebbecke et al. 1995) above
# this. ign_montpellier's tree over b00: 0.11 (median of its cells above 5 m); the roofs of both shared sets: -0.07
# to 0.00 (tree left out: b00's top 10.43 -> 2.58 m, truth 2.61; no other building's top moves by 0.05 m).
VEGETATION_EXCESS_GREEN = 0.05
VEGETATION_MAX_SHARE = 0.5  # more of the roof green than this: a green roof, kept
MAD_TO_SIGMA = 1.4826
# LiDAR: the ground grid, and the lowest-return ground filter for a cloud without ground points.
GROUND_CELL_M = 1.0
OPENING_WINDOW_M = 31.0  # wider than the buildings: an opening this wide removes them from the lowest returns
GROUND_TOLERANCE_M = 0.5  # a cell whose lowest return is within this of the opened surface is ground
LIDAR_CELL_M = 1.0  # the grid a footprint's LiDAR coverage is counted on
GROUND_CLASS, BUILDING_CLASS = 2, 6
NOT_BUILDING = (2, 3, 4, 5, 7, 9, 18)  # ground, vegetation, noise, water, high noise (ASPRS)
LIDAR_CHUNK = 2_000_000  # points read at a time
KINDS = ("ndsm", "dsm", "lidar")
# The model's roof shaping the solid: measured on ../shared/realworld (bench/results/real_surface.py prints the
# roof surface RMSE of each roof against the nDSM, and the LAZ's coverage at each density).
ROOF_CELL_M = 0.5  # a cloud's roof grid (a raster's own cells are used): an nDSM's usual cell
# Share of the footprint's cells holding data for the model's roof to shape the solid: between the real LAZ thinned to
# 1 point/m² (median 0.21; its roof 1.24 m off the nDSM, the image's 1.28) and to 3/m² (min 0.27; 1.18 m, the image's
# 1.28); an nDSM holds 1.00, the full LAZ 0.86 to 1.00.
MIN_ROOF_COVERAGE = 0.25
ROOF_MEDIAN_CELLS = 3  # the median's window: a roof feature narrower than about half of it (a chimney) goes


def file_identity(path) -> dict:
    """What resume compares of a model file: its resolved path, size and modification time."""
    stat = os.stat(path)
    return {"path": str(Path(path).resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def surface_files(ndsm=None, dsm=None, dtm=None, lidar=None) -> dict:
    """The given model files by role, each checked to exist (EngineError naming the flag otherwise)."""
    given = {role: path for role, path in (("ndsm", ndsm), ("dsm", dsm), ("dtm", dtm), ("lidar", lidar)) if path}
    for role, path in given.items():
        if not Path(path).is_file():
            raise EngineError(f"--{role} {path}: no such file: give the surface model's path")
    return given


def vegetation_at(photo, xy: np.ndarray) -> np.ndarray:
    """Whether the orthophoto's pixel at each of ``xy`` (its CRS) is vegetation (VEGETATION_EXCESS_GREEN);
    False off the image."""
    pixels = np.floor(photo.to_pixels(xy)).astype(np.int64)
    height, width = photo.rgb.shape[:2]
    seen = (pixels[:, 0] >= 0) & (pixels[:, 1] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] < height)
    rgb = photo.rgb[pixels[seen, 1], pixels[seen, 0]].astype(np.float64)
    red, green, blue = (rgb / np.maximum(rgb.sum(axis=1, keepdims=True), 1.0)).T
    found = np.zeros(len(xy), bool)
    found[seen] = 2.0 * green - red - blue > VEGETATION_EXCESS_GREEN
    return found


def trees_over_roof(photo, xy: np.ndarray) -> np.ndarray:
    """Which of a roof's samples at ``xy`` are a tree over it (vegetation in the orthophoto), none where most
    are (over VEGETATION_MAX_SHARE: a green roof, kept)."""
    green = vegetation_at(photo, xy)
    return green if green.sum() <= VEGETATION_MAX_SHARE * len(green) else np.zeros(len(green), bool)


def roof_summary(polygon, xy: np.ndarray, heights: np.ndarray, coverage: float, base_altitude, name: str,
                 top_percentile: float = TOP_PERCENTILE, eave_percentile: float = EAVE_PERCENTILE, photo=None):
    """The reading of a footprint from its model's samples inside it (cell centres or points, ``xy`` in the
    orthophoto's CRS, ``heights`` above the ground), ``coverage`` the share of the footprint they cover; with
    the orthophoto ``photo``, its green samples left out (module docstring)."""
    import shapely

    if coverage < MIN_COVERAGE:
        return SurfaceReading(None, None, base_altitude=base_altitude, coverage=coverage,
                              reason=f"the {name} covers {coverage:.0%} of the footprint (at least "
                                     f"{MIN_COVERAGE:.0%} needed)")
    roof = heights >= ROOF_FLOOR_M
    if photo is not None and roof.any():
        roof[np.flatnonzero(roof)[trees_over_roof(photo, xy[roof])]] = False
    if not roof.any():
        return SurfaceReading(None, None, base_altitude=base_altitude, coverage=coverage,
                              reason=f"the {name} shows no roof {ROOF_FLOOR_M:g} m or more above the ground in the "
                                     f"footprint")
    xy, heights = xy[roof], heights[roof]
    top = float(np.percentile(heights, top_percentile))
    upper = heights[heights >= np.percentile(heights, 90.0)]
    near_outline = shapely.distance(shapely.points(xy), polygon.exterior) <= EAVE_BAND_M
    band = heights[near_outline] if near_outline.any() else heights[heights <= np.percentile(heights, 10.0)]
    eave = min(float(np.percentile(band, eave_percentile)), top)
    return SurfaceReading(eave, top, spread(band), spread(upper), base_altitude=base_altitude, coverage=coverage)


def roof_shaped_heights(pixel_points: np.ndarray, roof: np.ndarray, base: float = 0.0) -> np.ndarray:
    """The heights in metres of a crop's cloud (x = column, y = -row, z = model height: walls up to
    ``engine.core.frame.EAVE_HEIGHT``) on the model's roof ``roof`` (metres per crop pixel, 0 off the footprint,
    :meth:`SurfaceModel.roof_raster`): a roof point takes the roof's height at its x, y (the footprint's nearest
    pixel), a wall point its share of the wall from ``base`` up to that height (walls run to the roof's edge)."""
    from scipy import ndimage

    from ..core.frame import EAVE_HEIGHT

    points = np.asarray(pixel_points, dtype=np.float64)
    _, (near_rows, near_cols) = ndimage.distance_transform_edt(~(roof > 0), return_indices=True)
    rows = np.clip(np.floor(-points[:, 1]).astype(np.int64), 0, roof.shape[0] - 1)
    cols = np.clip(np.floor(points[:, 0]).astype(np.int64), 0, roof.shape[1] - 1)
    at = roof[near_rows[rows, cols], near_cols[rows, cols]].astype(np.float64)
    share = np.clip(points[:, 2] / EAVE_HEIGHT, 0.0, 1.0)
    return np.where(points[:, 2] >= EAVE_HEIGHT, at, base + (at - base) * share)


def spread(values: np.ndarray) -> float:
    return max(MAD_TO_SIGMA * float(np.median(np.abs(values - np.median(values)))), SIGMA_FLOOR_M)


class SurfaceModel:
    """A surface model opened in the orthophoto's CRS; :meth:`read` gives a footprint's reading."""

    name = "surface model"
    files: dict = {}  # role (ndsm, dsm, dtm, lidar) -> path, set by open_surface_model
    ground_from: str | None = None
    percentiles = (TOP_PERCENTILE, EAVE_PERCENTILE)  # the top's and the eave's (bench/results/real_heights.py varies them)

    def read(self, polygon, photo=None) -> SurfaceReading:
        """The footprint's reading (``polygon`` in the orthophoto's CRS); with the orthophoto ``photo``, its
        green pixels are not roof."""
        raise NotImplementedError

    def roof_grid(self, polygon) -> tuple | None:
        """(heights above the ground per cell, NaN without data; the footprint's cells; the grid's affine
        transform, cell -> the orthophoto's CRS) of the model around the footprint, None where it has none."""
        raise NotImplementedError

    def roof_raster(self, polygon, photo, bounds, mask, top: float) -> tuple:
        """(the model's roof height above the ground at each pixel of ``mask``, 0 elsewhere, or None where the
        model holds too little of the roof; the share of the footprint's cells it holds data in) over the
        orthophoto ``photo``'s window ``bounds`` (col0, row0, col1, row1), ``mask`` the footprint there;
        nothing rises above ``top`` (the reading's robust top). Module docstring."""
        from affine import Affine
        from scipy import ndimage

        grid = self.roof_grid(polygon)
        if grid is None:
            return None, 0.0
        heights, inside, transform = grid
        held = inside & np.isfinite(heights)  # the model's density: a tree or the ground seen is data, filled below
        coverage = float(held.sum() / max(int(inside.sum()), 1))
        roof = held & (heights >= ROOF_FLOOR_M)
        if roof.any():
            rows, cols = np.nonzero(roof)
            x, y = apply(transform, cols + 0.5, rows + 0.5)
            trees = trees_over_roof(photo, np.column_stack([x, y]))
            roof[rows[trees], cols[trees]] = False
        if coverage < MIN_ROOF_COVERAGE or not roof.any():
            return None, coverage
        _, (near_rows, near_cols) = ndimage.distance_transform_edt(~roof, return_indices=True)
        smooth = ndimage.median_filter(heights[near_rows, near_cols], size=ROOF_MEDIAN_CELLS, mode="nearest")
        col0, row0 = bounds[:2]
        rows, cols = np.nonzero(mask)
        x, y = apply(photo.transform, cols + col0 + 0.5, rows + row0 + 0.5)
        grid_cols, grid_rows = apply(~Affine(*tuple(transform)[:6]), x, y)
        grid_rows = np.clip(np.floor(grid_rows).astype(np.int64), 0, heights.shape[0] - 1)
        grid_cols = np.clip(np.floor(grid_cols).astype(np.int64), 0, heights.shape[1] - 1)
        found = np.zeros(mask.shape, np.float32)
        found[rows, cols] = np.minimum(smooth[grid_rows, grid_cols], top)
        return found, coverage

    def facts(self) -> dict:
        """The manifest's ``surface``: the model, its files and where its ground came from."""
        return {"model": self.name, "files": {role: str(Path(path).resolve()) for role, path in self.files.items()},
                "ground_from": self.ground_from}

    def close(self) -> None:
        pass


def apply(transform, x, y) -> tuple:
    """An affine ``transform`` applied to arrays of x and y (affine's ``*`` on arrays is deprecated)."""
    a, b, c, d, e, f = tuple(transform)[:6]
    return a * x + b * y + c, d * x + e * y + f


def raster_crs_problem(dataset, path, target_crs):
    if dataset.crs is None and target_crs is not None:
        return (f"surface model {path} has no CRS: give a GeoTIFF with its CRS (gdal_edit.py -a_srs EPSG:xxxx)")
    return None


class RasterModel(SurfaceModel):
    """An nDSM, or a DSM with its DTM: GeoTIFFs (any GDAL raster), windowed reads in the orthophoto's CRS."""

    percentiles = CELL_PERCENTILES

    def __init__(self, surface_path, ground_path, target_crs, above_ground: bool):
        import rasterio
        from rasterio.enums import Resampling
        from rasterio.errors import RasterioError

        from rasterio.crs import CRS

        target_crs = CRS.from_user_input(target_crs) if target_crs is not None else None
        self.above_ground = above_ground
        self.name = "nDSM" if above_ground else "DSM"
        self.opened = []
        try:
            self.surface = self.warped(rasterio.open(surface_path), surface_path, target_crs, Resampling.nearest)
            self.ground = None
            if ground_path is not None:
                ground = rasterio.open(ground_path)
                self.opened.append(ground)
                problem = raster_crs_problem(ground, ground_path, target_crs)
                if problem:
                    raise EngineError(problem)
                self.ground = ground if self.same_grid(ground) else self.vrt(ground, Resampling.bilinear,
                                                                            target_crs, self.surface)
        except RasterioError as error:
            self.close()
            raise EngineError(f"cannot read surface model {surface_path if ground_path is None else ground_path}: "
                              f"{error}") from None

    def warped(self, dataset, path, target_crs, resampling):
        self.opened.append(dataset)
        problem = raster_crs_problem(dataset, path, target_crs)
        if problem:
            self.close()
            raise EngineError(problem)
        if dataset.count < 1:
            raise EngineError(f"surface model {path} has no band")
        if target_crs is None or dataset.crs is None or dataset.crs == target_crs:
            return dataset
        return self.vrt(dataset, resampling, target_crs)

    def vrt(self, dataset, resampling, target_crs, like=None):
        from rasterio.vrt import WarpedVRT

        grid = {} if like is None else {"transform": like.transform, "width": like.width, "height": like.height}
        warped = WarpedVRT(dataset, crs=target_crs, resampling=resampling, **grid)
        self.opened.append(warped)
        return warped

    def same_grid(self, dataset) -> bool:
        return (dataset.crs == self.surface.crs and dataset.transform == self.surface.transform
                and dataset.shape == self.surface.shape)

    def cells(self, polygon):
        """(window bounds col0, row0, col1, row1 on the surface's grid, the footprint's cells there)."""
        transform = self.surface.transform
        inverse = ~transform
        x0, y0, x1, y1 = polygon.bounds
        cols, rows = apply(inverse, np.array([x0, x1, x0, x1]), np.array([y0, y0, y1, y1]))
        col0, row0 = int(math.floor(cols.min())), int(math.floor(rows.min()))
        col1, row1 = int(math.ceil(cols.max())), int(math.ceil(rows.max()))

        def to_pixels(xy):
            c, r = apply(inverse, xy[:, 0], xy[:, 1])
            return np.column_stack([c, r])

        return (col0, row0, col1, row1), rasterise(polygon, to_pixels, (col0, row0), (row1 - row0, col1 - col0))

    def read_band(self, dataset, bounds) -> np.ndarray:
        """The window ``bounds`` of band 1 as float64, NaN where it has no data or lies off the raster."""
        from rasterio.windows import Window

        col0, row0, col1, row1 = bounds
        found = np.full((row1 - row0, col1 - col0), np.nan)
        c0, r0 = max(col0, 0), max(row0, 0)
        c1, r1 = min(col1, dataset.width), min(row1, dataset.height)
        if c1 > c0 and r1 > r0:
            values = dataset.read(1, window=Window(c0, r0, c1 - c0, r1 - r0), masked=True)
            found[r0 - row0:r1 - row0, c0 - col0:c1 - col0] = np.ma.filled(values.astype(np.float64), np.nan)
        return found

    def window_heights(self, polygon) -> tuple:
        """(window bounds, the footprint's cells, heights above the ground there with NaN, the ground's
        altitude under the footprint or None) on the surface's grid; a footprint on no cell reads nothing (heights
        None)."""
        bounds, inside = self.cells(polygon)
        if not inside.any():
            return bounds, inside, None, None
        values = self.read_band(self.surface, bounds)
        base_altitude = None
        if self.ground is not None:
            ground = self.read_band(self.ground, bounds)
            values = values - ground
            under = ground[inside & np.isfinite(ground)]
            base_altitude = float(np.median(under)) if under.size else None
        return bounds, inside, values, base_altitude

    def roof_grid(self, polygon) -> tuple | None:
        bounds, inside, values, _ = self.window_heights(polygon)
        if not inside.any():
            return None
        a, b, c, d, e, f = tuple(self.surface.transform)[:6]
        return values, inside, (a, b, c + a * bounds[0] + b * bounds[1], d, e, f + d * bounds[0] + e * bounds[1])

    def read(self, polygon, photo=None) -> SurfaceReading:
        bounds, inside, values, base_altitude = self.window_heights(polygon)
        if not inside.any():
            return SurfaceReading(None, None, coverage=0.0, reason=f"the footprint is smaller than one cell of "
                                                                   f"the {self.name}")
        valid = inside & np.isfinite(values)
        rows, cols = np.nonzero(valid)
        x, y = apply(self.surface.transform, cols + bounds[0] + 0.5, rows + bounds[1] + 0.5)
        return roof_summary(polygon, np.column_stack([x, y]), values[valid], valid.sum() / inside.sum(),
                            base_altitude, self.name, *self.percentiles, photo=photo)

    def close(self) -> None:
        for dataset in reversed(self.opened):
            dataset.close()
        self.opened = []


@dataclass
class Grid:
    """A north-up grid in the orthophoto's CRS: top-left corner (x0, y0), cell size, shape (rows, cols)."""

    x0: float
    y0: float
    cell: float
    shape: tuple

    def index(self, xy: np.ndarray) -> tuple:
        cols = np.floor((xy[:, 0] - self.x0) / self.cell).astype(np.int64)
        rows = np.floor((self.y0 - xy[:, 1]) / self.cell).astype(np.int64)
        return rows, cols

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        return np.column_stack([(xy[:, 0] - self.x0) / self.cell, (self.y0 - xy[:, 1]) / self.cell])


def lowest(grid: Grid, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Each cell's lowest altitude (NaN where no point falls)."""
    rows, cols = grid.index(xy)
    found = np.full(grid.shape[0] * grid.shape[1], np.inf)
    np.minimum.at(found, rows * grid.shape[1] + cols, z)
    found[np.isinf(found)] = np.nan
    return found.reshape(grid.shape)


def ground_cells(lowest_z: np.ndarray, cell: float) -> np.ndarray:
    """The cells of a lowest-return grid that are ground: within GROUND_TOLERANCE_M of its grey opening
    OPENING_WINDOW_M wide (which removes anything narrower than the window: buildings, trees)."""
    from scipy import ndimage

    filled = np.where(np.isfinite(lowest_z), lowest_z, np.nanmax(lowest_z))
    size = max(int(round(OPENING_WINDOW_M / cell)) | 1, 3)
    opened = ndimage.grey_opening(filled, size=(size, size))
    return np.isfinite(lowest_z) & (lowest_z - opened <= GROUND_TOLERANCE_M)


def interpolated(values: np.ndarray) -> np.ndarray:
    """A grid's NaN cells filled linearly from the others (nearest outside their hull), as a TIN would: a TIN of
    the known cells that border a gap, which are all a gap's triangles reach (and far fewer than all)."""
    from scipy import ndimage
    from scipy.interpolate import griddata

    known = np.isfinite(values)
    if known.all():
        return values
    rim = known & ndimage.binary_dilation(~known)
    rows, cols = np.nonzero(rim)
    missing = np.nonzero(~known)
    filled = values.copy()
    filled[missing] = griddata((rows, cols), values[rim], missing, method="linear")
    still = np.isnan(filled)
    if still.any():
        filled[still] = griddata((rows, cols), values[rim], np.nonzero(still), method="nearest")
    return filled


class LidarModel(SurfaceModel):
    """A LAS/LAZ cloud over the block: its ground gridded, its points indexed for each footprint."""

    name = "LiDAR cloud"

    def __init__(self, path, target_crs, area):
        from scipy.spatial import cKDTree

        xyz, classes, self.crs_note = read_lidar(path, target_crs, area)
        if len(xyz) < 3:
            raise EngineError(f"--lidar {path}: it has {len(xyz)} points over the orthophoto: give a cloud that "
                              f"covers the block (in its CRS, or with its CRS in the header)")
        x0, y0 = math.floor(xyz[:, 0].min()), math.ceil(xyz[:, 1].max())
        shape = (int(math.ceil((y0 - xyz[:, 1].min()) / GROUND_CELL_M)) + 1,
                 int(math.ceil((xyz[:, 0].max() - x0) / GROUND_CELL_M)) + 1)
        self.grid = Grid(x0, y0, GROUND_CELL_M, shape)
        ground_points = classes == GROUND_CLASS
        if ground_points.sum() >= 3:
            self.ground_from = "its ground class (2)"
            ground = lowest(self.grid, xyz[ground_points, :2], xyz[ground_points, 2])
            candidates = ~ground_points
        else:
            self.ground_from = "its lowest returns (the cloud has no ground class: ground-filtered)"
            lowest_z = lowest(self.grid, xyz[:, :2], xyz[:, 2])
            ground = np.where(ground_cells(lowest_z, GROUND_CELL_M), lowest_z, np.nan)
            candidates = np.ones(len(xyz), bool)
        if np.isfinite(ground).sum() < 3:
            raise EngineError(f"--lidar {path}: too few ground cells to make its terrain ({self.ground_from})")
        self.ground = interpolated(ground)
        keep = candidates & ~np.isin(classes, NOT_BUILDING)
        self.xyz, self.building = xyz[keep], classes[keep] == BUILDING_CLASS
        self.heights = self.xyz[:, 2] - self.ground_at(self.xyz[:, :2])
        self.tree = cKDTree(self.xyz[:, :2])

    def ground_at(self, xy: np.ndarray) -> np.ndarray:
        """The ground's altitude at ``xy``, bilinear between the grid's cell centres."""
        from scipy import ndimage

        pixels = self.grid.to_pixels(xy) - 0.5
        return ndimage.map_coordinates(self.ground, [pixels[:, 1], pixels[:, 0]], order=1, mode="nearest")

    def footprint_points(self, polygon) -> tuple:
        """(the footprint's points that are its roof, their coverage, whether class 6 gave them, the ground's
        altitude under the footprint or None; None for the points where the footprint is smaller than a cell)."""
        import shapely

        x0, y0, x1, y1 = polygon.bounds
        near = self.tree.query_ball_point(((x0 + x1) / 2, (y0 + y1) / 2), math.hypot(x1 - x0, y1 - y0) / 2 + 1e-6)
        near = np.asarray(near, dtype=np.int64)
        inside = near[shapely.contains_xy(polygon, self.xyz[near, 0], self.xyz[near, 1])] if near.size else near
        local = Grid(math.floor(x0), math.ceil(y1), LIDAR_CELL_M,
                     (int(math.ceil(y1 - math.floor(y0))) + 1, int(math.ceil(math.ceil(x1) - math.floor(x0))) + 1))
        cells = rasterise(polygon, local.to_pixels, (0, 0), local.shape)
        rows, cols = np.nonzero(cells)
        centres = np.column_stack([local.x0 + (cols + 0.5) * local.cell, local.y0 - (rows + 0.5) * local.cell])
        base_altitude = float(np.median(self.ground_at(centres))) if len(centres) else None
        if not cells.any():
            return None, 0.0, False, base_altitude

        def coverage(chosen):
            hit = np.zeros(local.shape, bool)
            r, c = local.index(self.xyz[chosen, :2])
            hit[np.clip(r, 0, local.shape[0] - 1), np.clip(c, 0, local.shape[1] - 1)] = True
            return float((hit & cells).sum() / cells.sum())

        building = inside[self.building[inside]]
        classified = coverage(building) >= MIN_COVERAGE
        chosen = building if classified else inside  # class 6 covers too little: every point left, trees may be
        return chosen, coverage(chosen), classified, base_altitude

    def read(self, polygon, photo=None) -> SurfaceReading:
        chosen, covered, classified, base_altitude = self.footprint_points(polygon)
        if chosen is None:
            return SurfaceReading(None, None, base_altitude=base_altitude, coverage=0.0,
                                  reason=f"the footprint is smaller than one {LIDAR_CELL_M:g} m cell of the LiDAR")
        return roof_summary(polygon, self.xyz[chosen, :2], self.heights[chosen], covered, base_altitude,
                            self.name, *self.percentiles, photo=None if classified else photo)

    def roof_grid(self, polygon) -> tuple | None:
        chosen = self.footprint_points(polygon)[0]
        if chosen is None:
            return None
        x0, y0, x1, y1 = polygon.bounds
        grid = Grid(math.floor(x0), math.ceil(y1), ROOF_CELL_M,
                    (int(math.ceil((math.ceil(y1) - y0) / ROOF_CELL_M)) + 1,
                     int(math.ceil((x1 - math.floor(x0)) / ROOF_CELL_M)) + 1))
        heights = np.full(grid.shape[0] * grid.shape[1], -np.inf)
        rows, cols = grid.index(self.xyz[chosen, :2])
        kept = (rows >= 0) & (cols >= 0) & (rows < grid.shape[0]) & (cols < grid.shape[1])
        np.maximum.at(heights, rows[kept] * grid.shape[1] + cols[kept], self.heights[chosen][kept])
        heights[np.isinf(heights)] = np.nan  # a cell's highest point, as a DSM's
        inside = rasterise(polygon, grid.to_pixels, (0, 0), grid.shape)
        return heights.reshape(grid.shape), inside, (grid.cell, 0.0, grid.x0, 0.0, -grid.cell, grid.y0)


def read_lidar(path, target_crs, area) -> tuple:
    """(xyz in the orthophoto's CRS, classes, how the CRS was taken) of a LAS/LAZ's points over ``area``
    (left, bottom, right, top in the orthophoto's CRS), read in chunks."""
    import laspy
    from pyproj import CRS, Transformer

    try:
        reader = laspy.open(str(path))
    except Exception as error:  # noqa: BLE001 - laspy raises its own and the LAZ backend's types
        raise EngineError(f"cannot read --lidar {path}: {error} (a LAZ needs a laspy backend: pip install lazrs)") \
            from None
    with reader:
        try:
            crs = reader.header.parse_crs()
        except Exception:  # noqa: BLE001 - a header's CRS record laspy cannot parse
            crs = None
        transformer, note = None, "the cloud's CRS"
        if crs is None:
            note = "no CRS in the cloud's header: taken to be the orthophoto's"
        elif target_crs is not None and CRS.from_user_input(crs) != CRS.from_user_input(target_crs):
            transformer = Transformer.from_crs(target_crs, crs, always_xy=True)
        left, bottom, right, top = area
        if transformer is not None:
            xs, ys = transformer.transform([left, right, left, right], [bottom, bottom, top, top])
            left, bottom, right, top = min(xs), min(ys), max(xs), max(ys)
        kept, classes = [], []
        try:
            for chunk in reader.chunk_iterator(LIDAR_CHUNK):
                x, y = np.asarray(chunk.x), np.asarray(chunk.y)
                over = (x >= left) & (x <= right) & (y >= bottom) & (y <= top)
                kept.append(np.column_stack([x[over], y[over], np.asarray(chunk.z)[over]]))
                classes.append(np.asarray(chunk.classification)[over])
        except Exception as error:  # noqa: BLE001 - the LAZ backend's errors
            raise EngineError(f"cannot read --lidar {path}: {error} (a LAZ needs a laspy backend: pip install "
                              f"lazrs)") from None
    xyz = np.concatenate(kept) if kept else np.zeros((0, 3))
    if transformer is not None and len(xyz):
        back = Transformer.from_crs(crs, target_crs, always_xy=True)
        xyz[:, 0], xyz[:, 1] = back.transform(xyz[:, 0], xyz[:, 1])
    return xyz, np.concatenate(classes) if classes else np.zeros(0, np.uint8), note


def open_surface_model(files: dict, target_crs, area) -> SurfaceModel | None:
    """The model of ``files`` (:func:`surface_files`: ``ndsm``, ``dsm`` + ``dtm`` or ``lidar``) in the
    orthophoto's CRS ``target_crs``; ``area``: the orthophoto's bounds (a LiDAR cloud is kept there). None
    without one."""
    if not files:
        return None
    if "lidar" in files:
        model = LidarModel(files["lidar"], target_crs, area)
    elif "ndsm" in files:
        model = RasterModel(files["ndsm"], None, target_crs, above_ground=True)
    else:
        model = RasterModel(files["dsm"], files["dtm"], target_crs, above_ground=False)
        model.ground_from = "the DTM"
    model.files = dict(files)
    return model
