"""A batch's files: each building's PLY, solid (GLB, its faces) and CityJSON, and the block's PLY, LAS, GLB,
CityJSON, orthophoto and manifest, each written atomically; and a building's cloud and solid in the block frame
(x, y: the image's CRS minus the block's origin, z above the ground, metres). LAS and CityJSON z are altitudes
(z plus the building's ``base_altitude``) where a surface model gave the ground's altitude, unless
``--heights-above-ground``; PLY z is always above the ground."""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..core.files import atomic_path, file_facts, read_ply, write_ply
from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from ..heights.rule import metric_points
from .store import MANIFEST_VERSION, record, write_json, write_record

FLAT_READ_SHARE = 0.1  # a roof read rising less than this share of a full roof (the network's 0 to 1) is flat


def to_block_frame(building, pixel_points: np.ndarray, transform, origin) -> np.ndarray:
    """A crop's pixel-height cloud (x = col, y = -row) -> metres: CRS x, y minus the block origin, z on heights."""
    a, _, c, _, e, f = transform
    metric = metric_points(pixel_points, abs(a), building.heights)
    metric[:, 0] = c + a * (building.origin[0] + pixel_points[:, 0]) - origin[0]
    metric[:, 1] = f + e * (building.origin[1] - pixel_points[:, 1]) - origin[1]
    return metric


def block_solid(building, pixel_points: np.ndarray, roof_pixels: np.ndarray, transform, origin, measured_roof=None):
    """The LoD2 solid of a crop in the block frame: footprint and roof heights in metres, like its cloud, its
    bottom where the building starts (its heights' base: OSM's min_height), its roof moved exactly onto its
    heights: the lowest roof vertex (where the walls end) at the eave, the highest at the top. A roof the network
    read flat (rising less than FLAT_READ_SHARE of a full roof, eaves to ridge, over its pixels), or one no plane
    could be fitted to, is flat at the top (:func:`heights_of_solid` records its eave there). ``measured_roof``: a
    surface model's roof (metres per crop pixel), which the solid follows as it is, steps and all."""
    from ..heights.rule import roof_metres
    from ..lod2.solid import build_solid

    a, _, c, _, e, f = transform
    gsd = abs(a)
    heights = building.heights
    if measured_roof is not None:
        solid = build_solid(building.mask, gsd, roof_heights=measured_roof, base=heights.base)
    else:
        read = roof_pixels[building.mask & (roof_pixels > 0)]
        if len(read) and np.ptp(np.percentile(read, [2, 98])) <= FLAT_READ_SHARE * (RIDGE_HEIGHT - EAVE_HEIGHT):
            roof = np.where(building.mask, heights.ridge, 0.0)
        else:
            roof = roof_metres(roof_pixels, heights, float(pixel_points[:, 2].max()))
        solid = build_solid(building.mask, gsd, roof_heights=roof, base=heights.base)  # walls from min_height
        solid = solid.roof_between(heights.eave, heights.ridge)
    # crop frame (x = col * gsd, y = -row * gsd) -> block frame; the roof planes move with the vertices
    return solid.moved((a / gsd, -e / gsd),
                       (c + a * building.origin[0] - origin[0], f + e * building.origin[1] - origin[1]))


def heights_of_solid(heights, solid):
    """``heights`` as the solid built on them (:func:`block_solid`) has them: a flat roof has its eave at its top."""
    from dataclasses import replace

    from ..lod2.solid import solid_heights

    _, eave, top = solid_heights(solid)
    return replace(heights, eave=heights.ridge) if top == eave else heights


def mesh_files(stem: str, suffix: str) -> list:
    """The files of a solid written as ``suffix`` (glb, obj, ply: --mesh-formats), the mesh first: an OBJ's
    .mtl beside it, a PLY named .solid.ply (``stem``.ply is the cloud)."""
    return {"glb": [f"{stem}.glb"], "obj": [f"{stem}.obj", f"{stem}.mtl"], "ply": [f"{stem}.solid.ply"]}[suffix]


def write_building(root: Path, building, points: np.ndarray, crs, origin, settings, plan: dict,
                   solid=None) -> dict:
    """A done building's files (its PLY, with ``settings.mesh`` its solid in each of ``settings.mesh_formats``
    and its faces, with ``settings.cityjson`` its CityJSON) in ``root``, then its record; returns the entry. A file
    that cannot be written fails this building alone (its record says why)."""
    name = f"buildings/{building.id}.ply"
    names = [name]
    try:
        if solid is not None and settings.mesh:
            from ..lod2.export import write_mesh
            from ..lod2.solid import save_solid

            for suffix in settings.mesh_suffixes:
                written = mesh_files(f"buildings/{building.id}", suffix)
                write_mesh(solid, root / written[0])
                names += written
            names.append(f"buildings/{building.id}.solid.npz")
            save_solid(solid, root / names[-1])  # for readers that need its faces (Blender) and the block's files
        if solid is not None and settings.cityjson:
            names.append(f"buildings/{building.id}.city.json")
            write_building_cityjson(root / names[-1], building, solid, crs, origin, settings)
        write_ply(root / name, points, {"height": points[:, 2]},
                  comments=[f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                            f"z: above the ground", f"crs: {crs_name(crs)}",
                            f"heights: base {building.heights.base:.3f} m, eave {building.heights.eave:.3f} m, "
                            f"top {building.heights.ridge:.3f} m (from {building.heights.source})"]
                  + ([f"ground altitude: {building.heights.base_altitude:.3f} m"]
                     if building.heights.base_altitude is not None else []))
        files = {written: file_facts(root / written) for written in names}
    except Exception as error:  # noqa: BLE001 - one building's files fail that building alone (a name, a disk)
        return write_record(root, record(building.id, "failed", f"its files could not be written: {error}", None,
                                         building.centroid, building.heights, building.warnings), settings, plan)
    warnings = building.warnings + (list(solid.warnings) if solid is not None else [])
    return write_record(root, {**record(building.id, "done", building.reason, name, building.centroid,
                                        building.heights, warnings, files), "roof_source": building.roof_source},
                        settings, plan)


def crs_name(crs) -> str:
    if crs is None:
        return "unknown (the orthophoto carries none)"
    from pyproj import CRS

    parsed = CRS.from_user_input(crs)
    authority = parsed.to_authority()
    return ":".join(authority) if authority else parsed.name


def write_block_meshes(folder: Path, parts: dict, settings) -> None:
    """block.glb, block.obj, block.solid.ply (``settings.mesh_formats``): every done building's solid (id ->
    its buildings/ID.solid.npz, block frame) in one file, an object (node, face index) per building."""
    from ..lod2.export import write_merged
    from ..lod2.solid import load_solid

    solids = {building_id: load_solid(path) for building_id, path in parts.items()}
    for suffix in settings.mesh_suffixes:
        write_merged(solids, folder / mesh_files("block", suffix)[0])


def altitude_offset(base_altitude, settings) -> float:
    """What LAS and CityJSON add to a building's z: its ground's altitude where known and wanted, else 0."""
    return 0.0 if base_altitude is None or settings.heights_above_ground else float(base_altitude)


def write_building_cityjson(path: Path, building, solid, crs, origin, settings) -> None:
    """buildings/ID.city.json: the building's solid in the CRS (the block frame plus the origin, z plus its
    ground's altitude: :func:`altitude_offset`), its heights."""
    from ..lod2.cityjson import height_attributes, reference_system_url, write_cityjson

    write_cityjson({building.id: solid}, path, reference_system=reference_system_url(crs),
                   offset=(origin[0], origin[1], altitude_offset(building.heights.base_altitude, settings)),
                   attributes={building.id: height_attributes(building.heights.as_dict())})


def write_block_cityjson(folder: Path, parts: list[Path]) -> None:
    """block.city.json: every done building's CityJSON (its buildings/ID.city.json) in one document, and
    block.city.jsonl: the same as CityJSONSeq, a building a line."""
    from ..lod2.cityjson import merge_city_json, write_document, write_seq

    document = write_document(merge_city_json([json.loads(part.read_text()) for part in parts]),
                              folder / "block.city.json")
    write_seq(document, folder / "block.city.jsonl")


def write_block(folder: Path, photo, footprints, buildings: list[dict], roots: dict, origin, settings,
                resumed: int, seconds: float, warnings=(), sun: dict | None = None, view: dict | None = None,
                surface: dict | None = None, ids: dict | None = None, pruned: int = 0,
                redone: dict | None = None) -> dict:
    """Merge the done buildings (each in its root: OUT or the staging folder) into block.ply and block.las,
    and write them, the orthophoto and the manifest (with ``warnings``, the run's plausibility warnings)
    into ``folder``; ``sun`` and ``view``: the sun the heights were read under and the view the leans were
    read in, and how each was found (``batch_sun``, ``batch_view``); ``surface``: the surface model's facts
    (``engine.heights.surface.SurfaceModel.facts``); ``ids``: where the buildings' ids came from
    (``engine.geo.footprints.IdChoice.as_dict``); ``pruned``: how many buildings no longer in the footprints
    the commit removes (--prune); ``redone``: why each building whose earlier done record was not taken was
    redone, by id (counted by reason in the manifest's ``redone``)."""
    import cv2

    done = [entry for entry in buildings if entry["status"] == "done"]
    clouds, indices, altitudes = [], [], []
    for number, entry in enumerate(buildings):
        if entry["status"] == "done":
            points, _ = read_ply(roots[entry["id"]] / entry["ply"])
            clouds.append(points)
            indices.append(np.full(len(points), number, np.int32))
            altitudes.append(np.full(len(points), altitude_offset(entry.get("base_altitude"), settings)))
    points = np.concatenate(clouds)
    index = np.concatenate(indices)
    unplaced = [entry["id"] for entry in done if entry.get("base_altitude") is None]
    if not settings.heights_above_ground and len(unplaced) < len(done) and unplaced:
        warnings = [*warnings, f"{len(unplaced)} of {len(done)} buildings have no ground altitude (the DTM does not "
                               f"cover them; first: {unplaced[0]}): their LAS and CityJSON z are above the ground"]
    comments = [f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                f"z: above the ground", f"crs: {crs_name(photo.crs)}",
                "building: index into manifest.json's buildings"]
    write_ply(folder / "block.ply", points, {"height": points[:, 2], "building": index}, comments=comments)
    write_las(folder / "block.las", points, index, origin, photo.crs, np.concatenate(altitudes))
    if settings.mesh:
        write_block_meshes(folder, {entry["id"]: roots[entry["id"]] / f"buildings/{entry['id']}.solid.npz"
                                    for entry in done}, settings)
    if settings.cityjson:
        write_block_cityjson(folder, [roots[entry["id"]] / f"buildings/{entry['id']}.city.json" for entry in done])
    encoded, png = cv2.imencode(".png", cv2.cvtColor(photo.rgb, cv2.COLOR_RGB2BGR))
    with atomic_path(folder / "orthophoto.png") as temporary:
        temporary.write_bytes(png.tobytes())
    counts = {status: sum(1 for b in buildings if b["status"] == status) for status in ("done", "skipped", "failed")}
    manifest = {"version": MANIFEST_VERSION, "crs": crs_name(photo.crs) if photo.crs else None,
                "crs_wkt": photo.crs, "origin": list(origin), "gsd": photo.gsd, **counts, "resumed": resumed,
                "redone": dict(Counter((redone or {}).values())), "pruned": pruned, "seconds": round(seconds, 3), "image": str(Path(photo.path).resolve()),
                "footprints": str(Path(footprints).resolve()), **(ids or {}),
                "orthophoto": {"file": "orthophoto.png", "bounds": list(photo.bounds)},
                "settings": asdict(settings), "warnings": list(warnings), "sun": sun, "view": view, "surface": surface,
                "buildings": buildings}
    write_json(folder / "manifest.json", manifest)
    return manifest


def write_las(path: Path, points: np.ndarray, index: np.ndarray, origin, crs, altitudes=None) -> None:
    """LAS 1.4 in CRS coordinates (millimetre steps), the CRS in the header as the WKT1 that LAS 1.4 asks for
    (OGC 01-009, GDAL's flavour), building index per point; z plus ``altitudes`` per point (the buildings'
    ground altitudes, :func:`altitude_offset`) where given."""
    import laspy
    from laspy.vlrs.known import WktCoordinateSystemVlr

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dim(laspy.ExtraBytesParams(name="building", type=np.int32,
                                                description="index into manifest buildings"))
    header.offsets = np.array([origin[0], origin[1], 0.0])
    header.scales = np.array([0.001, 0.001, 0.001])
    if crs is not None:
        from pyproj import CRS

        # laspy's add_crs writes pyproj's default, WKT2
        header.vlrs.append(WktCoordinateSystemVlr(CRS.from_user_input(crs).to_wkt(version="WKT1_GDAL")))
        header.global_encoding.wkt = True
    las = laspy.LasData(header)
    las.x = points[:, 0].astype(np.float64) + origin[0]
    las.y = points[:, 1].astype(np.float64) + origin[1]
    las.z = points[:, 2].astype(np.float64) + (0.0 if altitudes is None else altitudes)
    las.building = index
    with atomic_path(path) as temporary:
        las.write(str(temporary))
