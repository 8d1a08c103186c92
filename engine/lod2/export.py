"""Building solids written as OBJ, PLY or GLB, each keeping the ground / wall / roof label of every face.

- PLY: one mesh with a per-face ``kind`` property (0 ground, 1 wall, 2 roof), z up like the clouds;
- OBJ: one object with a group and a material per kind (``usemtl``), plus its ``.mtl``, Y up;
- GLB: one node per kind, each with its own material, +Y up.

glTF 2.0 is +Y up by definition, and Blender (like most tools) reads OBJ as
Y up, so both are written with the engine's z-up frame turned by ``y_up``:
(x, y, z) -> (x, z, -y). Their importers turn that back, so every format
opens upright, standing where its PLY cloud stands.

``write_merged`` puts many solids (a city block) into one file of any of the
three: an OBJ object, GLB nodes or a PLY ``building`` face index per building.
Every file is written atomically.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import EngineError
from ..core.files import atomic_path
from .solid import BuildingSolid, KINDS

MESH_FORMATS = (".obj", ".ply", ".glb")
# Display colours (linear RGB) of the three kinds, shared by every format.
KIND_COLOURS = {"ground": (0.25, 0.25, 0.25), "wall": (0.80, 0.78, 0.72), "roof": (0.62, 0.20, 0.14)}
# z up -> Y up: a rotation (determinant 1), so triangles keep their winding and face outwards still.
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def y_up(vertices: np.ndarray) -> np.ndarray:
    """The engine's z-up vertices (x, y, z) in the Y-up frame of glTF and OBJ: (x, z, -y)."""
    return np.asarray(vertices, dtype=np.float64) @ Y_UP.T


def _format_of(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_FORMATS:
        raise EngineError(f"cannot write a mesh as {Path(path).name}: use a name ending in .obj, .ply or .glb")
    return suffix


def _kind_meshes(solid: BuildingSolid):
    """(kind name, trimesh) per kind present, each with only the vertices it uses, Y up (for glTF)."""
    import trimesh

    parts = []
    for kind, name in enumerate(KINDS):
        faces = solid.faces[solid.face_kinds == kind]
        if not len(faces):
            continue
        used, local = np.unique(faces, return_inverse=True)
        mesh = trimesh.Trimesh(y_up(solid.vertices[used]), local.reshape(-1, 3), process=False)
        colour = np.array([*KIND_COLOURS[name], 1.0])
        mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
            name=name, baseColorFactor=colour, roughnessFactor=0.8, metallicFactor=0.0))
        parts.append((name, mesh))
    return parts


def _write_obj(solids: dict, path: Path, temporary: Path) -> None:
    """OBJ of solids (name -> BuildingSolid): an object per solid, a group and material per kind in it."""
    library = path.with_suffix(".mtl")
    lines = ["# Y up: x, then the height, then minus the engine's y", f"mtllib {library.name}"]
    first = 1  # OBJ counts vertices from 1, over the whole file
    for building, solid in solids.items():
        lines.append(f"o {building}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in y_up(solid.vertices)]
        for kind, name in enumerate(KINDS):
            lines += [f"g {name}", f"usemtl {name}"]
            lines += [f"f {a + first} {b + first} {c + first}" for a, b, c in solid.faces[solid.face_kinds == kind]]
        first += len(solid.vertices)
    materials = []
    for name, colour in KIND_COLOURS.items():
        materials += [f"newmtl {name}", "Kd {:.3f} {:.3f} {:.3f}".format(*colour), "Ka 0 0 0", "d 1", ""]
    with atomic_path(library) as library_temporary:
        library_temporary.write_text("\n".join(materials))
    temporary.write_text("\n".join(lines) + "\n")


def _ply_bytes(solids: dict, merged: bool) -> bytes:
    """Binary PLY of solids in one mesh, z up: a ``kind`` per face, and merged a ``building`` (the solid's index
    in ``solids``)."""
    import trimesh

    parts = list(solids.values())
    starts = np.cumsum([0] + [len(solid.vertices) for solid in parts])[:-1]
    mesh = trimesh.Trimesh(np.concatenate([solid.vertices for solid in parts]),
                           np.concatenate([solid.faces + start for solid, start in zip(parts, starts)]), process=False)
    mesh.face_attributes["kind"] = np.concatenate([solid.face_kinds for solid in parts]).astype(np.uint8)
    if merged:
        mesh.face_attributes["building"] = np.concatenate(
            [np.full(len(solid.faces), number, np.int32) for number, solid in enumerate(parts)])
    return mesh.export(file_type="ply", encoding="binary")


def _write(solids: dict, path: Path, merged: bool) -> Path:
    """Solids (name -> BuildingSolid, one frame) in one file of the format its name says; ``merged``: a node
    (GLB) or a ``building`` face index (PLY) per solid."""
    import trimesh

    suffix = _format_of(path)
    with atomic_path(path) as temporary:
        if suffix == ".obj":
            _write_obj(solids, path, temporary)
        elif suffix == ".ply":
            temporary.write_bytes(_ply_bytes(solids, merged))
        else:
            scene = trimesh.Scene()
            for building, solid in solids.items():
                for name, mesh in _kind_meshes(solid):
                    label = f"{building} {name}" if merged else name
                    scene.add_geometry(mesh, node_name=label, geom_name=label)
            temporary.write_bytes(scene.export(file_type="glb"))
    return path


def write_mesh(solid: BuildingSolid, path) -> Path:
    """Write a solid as OBJ (with its .mtl), PLY or GLB, chosen by the file name; returns the path."""
    return _write({"building": solid}, Path(path), merged=False)


def write_merged(solids: dict, path) -> Path:
    """Many solids (name -> BuildingSolid, all in one frame: a city block) in one OBJ (an object per solid, with
    its .mtl), PLY (a ``building`` index per face) or GLB (a node per solid and kind), chosen by the name."""
    if not solids:
        raise EngineError("no building solids to merge into a block")
    return _write(solids, Path(path), merged=True)


def write_merged_glb(solids: dict, path) -> Path:
    """:func:`write_merged` into a file that must be a GLB."""
    path = Path(path)
    if _format_of(path) != ".glb":
        raise EngineError(f"a merged block is written as GLB: name it .glb, not {path.name}")
    return write_merged(solids, path)
