"""Building solids (LoD2): vertical walls on a simplified footprint, planar roof faces, a ground face.

The design is chosen to be watertight by construction:

1. the footprint mask becomes simplified polygons, holes kept (``footprint``);
2. roof planes are fitted to a roof height raster (``roof``); the raster is
   given (a roof network's height field) or built from a cloud;
3. each footprint polygon is cut by the 2-D lines where two neighbouring
   planes meet (ridges, hips, valleys); each cell takes the plane most of its
   pixels chose, and cells of one plane merge into a roof face;
4. every roof face lies exactly on its plane; where neighbouring faces meet
   at different heights a vertical step joins them; faces are triangulated
   with earcut on exactly their boundary vertices, walls run from each
   straight stretch of the outline down to the base, and the bottom is the
   footprint at z = base (0, the ground, unless the building starts higher:
   OpenStreetMap's ``min_height``).

Shared edges therefore have the same vertices on both sides, and the result
is checked: closed, consistently oriented, outward-facing. Should the check
fail, the roof is rebuilt with one height per 2-D vertex (the highest plane
meeting there), a single-valued surface over the footprint that is closed
and free of self-intersections by construction, though not exactly planar
where faces disagree. Where no plane can be fitted (too few roof points, a
degenerate cloud), the solid is the footprint with a flat roof at the median
roof height. Each fallback adds a warning.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mapbox_earcut
import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient
from shapely.ops import polygonize, unary_union

from ..errors import EngineError
from .outline import as_polygons, outline_polygons
from .planes import fit_planes, height_raster, label_pixels, pixel_centres, plane_heights

GROUND, WALL, ROOF = 0, 1, 2
KINDS = ("ground", "wall", "roof")
PLANE_TOLERANCE_SHARE = 0.02  # default plane tolerance: this share of the footprint's longer side
MIN_WALL_SHARE = 0.02  # no roof vertex lower than this share of the median roof's height over the base (upright walls)
# A footprint of fewer pixels than this has its planes fitted on a grid that many times finer (its raster resampled):
# the fit's erosion, smoothing and band test count pixels, and at satellite GSD (0.5 m/px, a house 20 x 16 px) a
# hip face is too few pixels for them, so 57 of 100 drawn hip houses fell back to a flat roof.
FIT_PIXELS = 5000


@dataclass
class Surface:
    """One planar face of the solid: vertex index rings, the first the boundary (counter-clockwise seen from
    outside), the others holes; ``plane`` is the roof plane's index (-1 for ground and walls)."""

    kind: int
    rings: list
    plane: int = -1


@dataclass
class BuildingSolid:
    vertices: np.ndarray  # (V, 3) building frame, the cloud's units
    faces: np.ndarray  # (F, 3) triangles, counter-clockwise seen from outside
    face_kinds: np.ndarray  # (F,) GROUND, WALL or ROOF
    face_surfaces: np.ndarray  # (F,) index into surfaces
    surfaces: list
    planes: np.ndarray  # (K, 3) roof planes z = a x + b y + c
    warnings: list = field(default_factory=list)
    flat_fallback: bool = False

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def part(self, kind: int):
        """The triangles (and all vertices) of one kind: ground, wall or roof."""
        return self.vertices, self.faces[self.face_kinds == kind]

    def moved(self, scale, shift) -> "BuildingSolid":
        """The solid in another frame: x' = scale[0] x + shift[0], y' = scale[1] y + shift[1] (an image's
        transform, a block's origin), z kept; its roof planes follow. Scales are positive: a mirror would turn
        the faces inside out."""
        from dataclasses import replace

        (sx, sy), (dx, dy) = scale, shift
        if not (sx > 0 and sy > 0):
            raise EngineError(f"a solid is moved by positive scales only, not {sx}, {sy}")
        vertices = np.asarray(self.vertices, dtype=np.float64).copy()
        vertices[:, 0] = sx * vertices[:, 0] + dx
        vertices[:, 1] = sy * vertices[:, 1] + dy
        a, b, c = np.asarray(self.planes, dtype=np.float64).reshape(-1, 3).T
        planes = np.column_stack([a / sx, b / sy, c - a * dx / sx - b * dy / sy])
        return replace(self, vertices=vertices, planes=planes)

    def roof_between(self, eave: float, top: float) -> "BuildingSolid":
        """The solid with its roof moved exactly onto ``eave`` .. ``top``: each roof vertex (the walls' tops are
        roof vertices) mapped affinely in z, the lowest onto ``eave``, the highest onto ``top``, so planar faces stay
        planar and walls vertical; the ground stays. A roof of one height (a flat one) goes to ``top``."""
        from dataclasses import replace

        roof = np.unique(self.faces[self.face_kinds == ROOF])
        vertices = np.asarray(self.vertices, dtype=np.float64).copy()
        low, high = float(vertices[roof, 2].min()), float(vertices[roof, 2].max())
        flat = high - low < 1e-9 * max(abs(high), 1.0)
        scale = 0.0 if flat else (top - eave) / (high - low)
        start = top if flat else eave
        vertices[roof, 2] = start + (vertices[roof, 2] - low) * scale
        a, b, c = np.asarray(self.planes, dtype=np.float64).reshape(-1, 3).T
        return replace(self, vertices=vertices, planes=np.column_stack([a * scale, b * scale,
                                                                        start + (c - low) * scale]))

    def roof_heights_at(self, xy: np.ndarray) -> np.ndarray:
        """The roof's height over each of ``xy`` (N, 2; its frame): the highest roof triangle over it, NaN where
        none is."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        found = np.full(len(xy), np.nan)
        for triangle in np.asarray(self.vertices, dtype=np.float64)[self.faces[self.face_kinds == ROOF]]:
            (x0, y0, _), (x1, y1, _), (x2, y2, _) = triangle
            det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
            if abs(det) < 1e-12:
                continue
            low, high = triangle[:, :2].min(axis=0) - 1e-9, triangle[:, :2].max(axis=0) + 1e-9
            near = np.nonzero(((xy >= low) & (xy <= high)).all(axis=1))[0]
            px, py = xy[near, 0], xy[near, 1]
            w0 = ((y1 - y2) * (px - x2) + (x2 - x1) * (py - y2)) / det
            w1 = ((y2 - y0) * (px - x2) + (x0 - x2) * (py - y2)) / det
            weights = np.column_stack([w0, w1, 1.0 - w0 - w1])
            over = (weights >= -1e-9).all(axis=1)
            found[near[over]] = np.fmax(found[near[over]], weights[over] @ triangle[:, 2])
        return found

    def roof_plane_distance(self) -> float:
        """The largest distance of a roof face's vertex from its plane (0 for a perfectly planar roof)."""
        worst = 0.0
        for surface in self.surfaces:
            if surface.kind != ROOF or surface.plane < 0:
                continue
            a, b, c = self.planes[surface.plane]
            corners = self.vertices[np.concatenate(surface.rings)]
            distance = np.abs(a * corners[:, 0] + b * corners[:, 1] + c - corners[:, 2]) / np.sqrt(a * a + b * b + 1)
            worst = max(worst, float(distance.max()))
        return worst


def _plane_pairs(labels: np.ndarray, count: int, min_contact_px: int = 3) -> list:
    """Pairs of planes whose pixels touch along at least ``min_contact_px`` pixel sides."""
    contacts = np.zeros((count, count), dtype=np.int64)
    for first, second in ((labels[:, :-1], labels[:, 1:]), (labels[:-1, :], labels[1:, :])):
        touching = (first >= 0) & (second >= 0) & (first != second)
        np.add.at(contacts, (first[touching], second[touching]), 1)
    contacts = contacts + contacts.T
    return [(i, j) for i in range(count) for j in range(i + 1, count) if contacts[i, j] >= min_contact_px]


def _meeting_line(plane_i, plane_j, polygon: Polygon):
    """The 2-D line where two planes are equal, long enough to cross ``polygon`` (None for parallel planes)."""
    da, db, dc = np.asarray(plane_i) - np.asarray(plane_j)
    norm = np.hypot(da, db)
    if norm < 1e-4:
        return None
    normal = np.array([da, db]) / norm
    centre = np.array(polygon.centroid.coords[0])
    foot = centre - normal * ((da * centre[0] + db * centre[1] + dc) / norm)
    return _line_across(foot, np.array([-normal[1], normal[0]]), polygon)


def _line_across(point, direction, polygon: Polygon) -> LineString:
    """The line through ``point`` along ``direction`` (unit), long enough to cross the whole polygon."""
    minx, miny, maxx, maxy = polygon.bounds
    reach = 2.0 * np.hypot(maxx - minx, maxy - miny) + float(np.hypot(*(point - polygon.centroid.coords[0])))
    return LineString([point - reach * direction, point + reach * direction])


def _boundary_line(labels: np.ndarray, i: int, j: int, pixel_size: float, polygon: Polygon):
    """For parallel planes (two flat roofs at two levels), which never meet: the straight line that best
    follows the pixels where their labels touch, long enough to cross ``polygon`` (None if too few)."""
    points = []
    sides = ((labels[:, :-1], labels[:, 1:], (0.0, 0.5)), (labels[:-1, :], labels[1:, :], (0.5, 0.0)))
    for first, second, shift in sides:  # shift: (rows, columns) from a pixel's centre to the side it shares
        rows, cols = np.nonzero(((first == i) & (second == j)) | ((first == j) & (second == i)))
        points.append(np.column_stack([(cols + 0.5 + shift[1]) * pixel_size, -(rows + 0.5 + shift[0]) * pixel_size]))
    points = np.concatenate(points)
    if len(points) < 3:
        return None
    centre = points.mean(axis=0)
    return _line_across(centre, np.linalg.svd(points - centre, full_matrices=False)[2][0], polygon)


def _cell_label(cell: Polygon, labels: np.ndarray, pixel_size: float, xs, ys, planes) -> int:
    minx, miny, maxx, maxy = cell.bounds
    c0, c1 = max(int(minx / pixel_size), 0), min(int(np.ceil(maxx / pixel_size)), labels.shape[1])
    r0, r1 = max(int(-maxy / pixel_size), 0), min(int(np.ceil(-miny / pixel_size)), labels.shape[0])
    if c1 > c0 and r1 > r0:
        window = labels[r0:r1, c0:c1]
        inside = shapely.contains_xy(cell, xs[r0:r1, c0:c1], ys[r0:r1, c0:c1]) & (window >= 0)
        if inside.any():
            return int(np.bincount(window[inside], minlength=len(planes)).argmax())
    # A sliver without a pixel centre: the label of the pixel nearest to it.
    point = cell.representative_point()
    valid = np.argwhere(labels >= 0)
    centres = np.column_stack([(valid[:, 1] + 0.5) * pixel_size, -(valid[:, 0] + 0.5) * pixel_size])
    nearest = np.argmin(np.hypot(centres[:, 0] - point.x, centres[:, 1] - point.y))
    return int(labels[valid[nearest, 0], valid[nearest, 1]])


def roof_faces(polygon: Polygon, planes: np.ndarray, pairs: list, labels, pixel_size: float):
    """The footprint polygon cut into roof faces: [(plane index, polygon)], the faces tiling the polygon."""
    if len(planes) == 1 or not pairs:
        best = 0 if len(planes) == 1 else _cell_label(polygon, labels, pixel_size, *pixel_centres(labels.shape,
                                                                                                 pixel_size), planes)
        return [(best, polygon)]
    lines = []
    for i, j in pairs:
        line = _meeting_line(planes[i], planes[j], polygon)
        line = _boundary_line(labels, i, j, pixel_size, polygon) if line is None else line
        if line is not None:
            lines.append(line)
    linework = unary_union([polygon.boundary, *[line.intersection(polygon.buffer(pixel_size)) for line in lines]])
    cells = [cell for cell in polygonize(linework) if polygon.contains(cell.representative_point())]
    xs, ys = pixel_centres(labels.shape, pixel_size)
    grouped: dict = {}
    for cell in cells:
        grouped.setdefault(_cell_label(cell, labels, pixel_size, xs, ys, planes), []).append(cell)
    faces = [(plane, part) for plane, group in sorted(grouped.items()) for part in as_polygons(unary_union(group))]
    # Counter-clockwise seen from above (holes clockwise), and no zero-area slivers.
    return [(plane, orient(part, 1.0)) for plane, part in faces if part.area > 1e-9 * polygon.area]


class _Vertices:
    """2-D vertices shared by every ring, merged within a tolerance, and rings noded on them."""

    def __init__(self, rings: list, tolerance: float):
        points = np.concatenate(rings)
        tree = cKDTree(points)
        keep = np.ones(len(points), dtype=bool)
        for i in range(len(points)):
            if keep[i]:
                for j in tree.query_ball_point(points[i], tolerance):
                    keep[j] = j == i
        self.points = points[keep]
        self.tolerance = tolerance
        self.tree = cKDTree(self.points)

    def index(self, point) -> int:
        return int(self.tree.query(point)[1])

    def node(self, ring: np.ndarray) -> list:
        """Vertex indices of a closed ring (no repeated end), with every shared vertex on its edges inserted."""
        indices = [self.index(point) for point in ring]
        noded = []
        for start, end in zip(indices, indices[1:] + indices[:1]):
            noded.append(start)
            a, b = self.points[start], self.points[end]
            edge = b - a
            length = float(np.hypot(*edge))
            if length <= self.tolerance:
                continue
            candidates = self.tree.query_ball_point((a + b) / 2, length / 2 + self.tolerance)
            between = []
            for candidate in candidates:
                if candidate in (start, end):
                    continue
                offset = self.points[candidate] - a
                along = float(np.dot(offset, edge)) / length
                across = abs(float(edge[0] * offset[1] - edge[1] * offset[0])) / length
                if self.tolerance < along < length - self.tolerance and across <= self.tolerance:
                    between.append((along, candidate))
            noded.extend(candidate for _, candidate in sorted(between))
        return [v for k, v in enumerate(noded) if v != noded[k - 1]]


def _ring_coords(ring) -> np.ndarray:
    coords = np.asarray(ring.coords)[:, :2]
    return coords[:-1] if len(coords) > 1 and np.allclose(coords[0], coords[-1]) else coords


def _drop_collinear(rings: list, points: np.ndarray, tolerance: float) -> list:
    """Remove vertices that lie on a straight edge in every ring they belong to (same vertices in all rings)."""
    needed = set()
    seen = set()
    for ring in rings:
        for k, vertex in enumerate(ring):
            seen.add(vertex)
            a, b, c = points[ring[k - 1]], points[vertex], points[ring[(k + 1) % len(ring)]]
            edge = c - a
            length = float(np.hypot(*edge))
            across = abs(float(edge[0] * (b - a)[1] - edge[1] * (b - a)[0])) / max(length, 1e-12)
            if across > tolerance or float(np.dot(b - a, edge)) <= 0 or float(np.dot(c - b, edge)) <= 0:
                needed.add(vertex)
    removable = seen - needed
    return [[v for v in ring if v not in removable] for ring in rings]


def _triangulate(rings: list, coords: np.ndarray) -> np.ndarray:
    """Earcut triangles (T, 3) of rings of vertex indices (first the boundary) over 2-D coords (V, 2)."""
    flat = np.concatenate([coords[ring] for ring in rings]).astype(np.float64)
    ends = np.cumsum([len(ring) for ring in rings]).astype(np.uint32)
    local = mapbox_earcut.triangulate_float64(flat, ends).reshape(-1, 3)
    return np.concatenate(rings)[local]


def _orient(triangles: np.ndarray, coords: np.ndarray, upward: bool) -> np.ndarray:
    """Earcut's triangles all turn one way: flip them together (never one by one, which would let a
    zero-area triangle between collinear vertices turn against its neighbours) to face up or down."""
    a, b, c = coords[triangles[:, 0]], coords[triangles[:, 1]], coords[triangles[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return triangles[:, ::-1].copy() if (area.sum() < 0) == upward else triangles


def _plan(polygon: Polygon, faces_2d: list, tolerance: float):
    """The 2-D subdivision of one footprint polygon: shared vertex coords, outline rings, per face its rings
    as vertex indices (noded, so neighbours list the same vertices along a shared edge) and which of the
    faces these are."""
    outline = [_ring_coords(polygon.exterior), *[_ring_coords(hole) for hole in polygon.interiors]]
    roof_rings = [[_ring_coords(face.exterior), *[_ring_coords(h) for h in face.interiors]]
                  for _, face, _ in faces_2d]
    shared = _Vertices([*outline, *[ring for rings in roof_rings for ring in rings]], tolerance)
    noded = [shared.node(ring) for ring in outline] + [shared.node(ring) for rings in roof_rings for ring in rings]
    noded = _drop_collinear(noded, shared.points, tolerance * 10)
    outline_rings, rest = noded[:len(outline)], noded[len(outline):]
    face_rings, kept = [], []
    for index, rings in enumerate(roof_rings):
        own, rest = rest[:len(rings)], rest[len(rings):]
        if len(own[0]) >= 3:  # a face or hole that merging vertices collapsed had no area: drop it
            face_rings.append([own[0]] + [hole for hole in own[1:] if len(hole) >= 3])
            kept.append(index)
    outline_rings = [outline_rings[0]] + [hole for hole in outline_rings[1:] if len(hole) >= 3]
    return shared.points, outline_rings, face_rings, kept


class _Mesh:
    """Vertices, triangles, their kinds and the planar surfaces they belong to, gathered part by part."""

    def __init__(self):
        self.vertices, self.faces, self.kinds, self.owners, self.surfaces = [], [], [], [], []
        self.count = 0

    def vertex(self, point) -> int:
        self.vertices.append(np.asarray(point, dtype=np.float64))
        self.count += 1
        return self.count - 1

    def add(self, triangles, kind: int, rings: list, plane: int = -1) -> None:
        self.faces.append(np.asarray(triangles, dtype=np.int64).reshape(-1, 3))
        self.kinds.append(np.full(len(self.faces[-1]), kind, np.uint8))
        self.owners.append(np.full(len(self.faces[-1]), len(self.surfaces), np.int64))
        self.surfaces.append(Surface(kind, [np.asarray(ring, dtype=np.int64) for ring in rings], plane))

    def add_vertical(self, ring: list, kind: int = WALL) -> None:
        """A vertical polygon (3-D vertex ids, counter-clockwise seen from outside), triangulated in its plane."""
        points = np.array([self.vertices[v] for v in ring])
        direction = points[:, :2].max(axis=0) - points[:, :2].min(axis=0)
        direction = direction / max(np.linalg.norm(direction), 1e-12)
        plane = np.column_stack([(points[:, :2] - points[0, :2]) @ direction, points[:, 2]])
        local = _triangulate([list(range(len(ring)))], plane)
        ring_area = float(np.sum(plane[:, 0] * np.roll(plane[:, 1], -1) - np.roll(plane[:, 0], -1) * plane[:, 1]))
        local = _orient(local, plane, upward=ring_area > 0)
        self.add(np.asarray(ring)[local], kind, [ring])

    def arrays(self):
        return (np.array(self.vertices), np.concatenate(self.faces).astype(np.int64), np.concatenate(self.kinds),
                np.concatenate(self.owners), self.surfaces)


def _lift_continuous(mesh: _Mesh, coords, outline_rings, face_rings, face_planes, planes, face_ranges,
                     base: float) -> None:
    """One height per 2-D vertex, the highest plane of the faces meeting there: a single-valued roof over a
    bottom at ``base``."""
    height = np.full(len(coords), -np.inf)
    for plane, rings, (low, high) in zip(face_planes, face_rings, face_ranges):
        members = np.unique(np.concatenate(rings))
        own = plane_heights(planes[plane:plane + 1], coords[members, 0], coords[members, 1])[:, 0]
        height[members] = np.maximum(height[members], np.clip(own, low, high))
    height = np.where(np.isfinite(height), height, min(low for low, _ in face_ranges))
    top = [mesh.vertex((*point, z)) for point, z in zip(coords, height)]
    bottom = [mesh.vertex((*point, base)) for point in coords]
    top, bottom = np.array(top), np.array(bottom)
    for plane, rings in zip(face_planes, face_rings):
        mesh.add(top[_orient(_triangulate(rings, coords), coords, upward=True)], ROOF, [top[r] for r in rings], plane)
    mesh.add(bottom[_orient(_triangulate(outline_rings, coords), coords, upward=False)], GROUND,
             [bottom[r[::-1]] for r in outline_rings])
    for ring in outline_rings:  # counter-clockwise exterior, clockwise holes: outward is to the right
        for start, end in _straight_runs(ring, coords):
            run = [ring[k % len(ring)] for k in range(start, end + 1)]
            pairs = list(zip(run[:-1], run[1:]))  # bottom a, b and top b, a: counter-clockwise from outside
            triangles = [[bottom[a], bottom[b], top[b]] for a, b in pairs] + [[bottom[a], top[b], top[a]]
                                                                             for a, b in pairs]
            mesh.add(triangles, WALL, [[*bottom[run], *top[run[::-1]]]])


def _lift_stepped(mesh: _Mesh, coords, outline_rings, face_rings, face_planes, planes, face_ranges,
                  same_height: float, base: float) -> None:
    """Each roof face at exactly its own plane; where two faces meet at heights more than ``same_height``
    apart, a vertical step joins them (heights closer than that are merged to the higher); the bottom at
    ``base``."""
    coords = [np.asarray(point) for point in coords]

    def raw(face, v):
        plane = planes[face_planes[face]]
        return float(np.clip(plane[0] * coords[v][0] + plane[1] * coords[v][1] + plane[2], *face_ranges[face]))

    owner = {}  # directed 2-D edge -> face
    for face, rings in enumerate(face_rings):
        for ring in rings:
            for a, b in zip(ring, ring[1:] + ring[:1]):
                owner[(a, b)] = face
    # Where two faces' heights cross along their shared edge, the edge gets a vertex at the crossing.
    crossing = {}
    for (a, b), face in owner.items():
        other = owner.get((b, a))
        if other is None or face > other:
            continue
        da, db = raw(face, a) - raw(other, a), raw(face, b) - raw(other, b)
        if abs(da) > same_height and abs(db) > same_height and da * db < 0:
            t = da / (da - db)
            coords.append(coords[a] + t * (coords[b] - coords[a]))
            crossing[(a, b)] = crossing[(b, a)] = len(coords) - 1

    def split(ring):
        out = []
        for a, b in zip(ring, ring[1:] + ring[:1]):
            out.append(a)
            if (a, b) in crossing:
                out.append(crossing[(a, b)])
        return out

    face_rings = [[split(ring) for ring in rings] for rings in face_rings]
    coords = np.array(coords)
    # The distinct heights at each 2-D vertex, one 3-D vertex each; the ground vertex under the outline.
    heights_at: dict = {}
    for face, rings in enumerate(face_rings):
        for v in {v for ring in rings for v in ring}:
            heights_at.setdefault(v, []).append((raw(face, v), face))
    lifted, column = {}, {}  # (face, v) -> 3-D id; v -> [(height, id)] bottom to top
    for v, entries in heights_at.items():
        entries.sort()
        groups = [[entries[0]]]
        for entry in entries[1:]:
            if entry[0] - groups[-1][-1][0] > same_height:
                groups.append([])
            groups[-1].append(entry)
        column[v] = []
        for group in groups:
            z = max(h for h, _ in group)
            vertex = mesh.vertex((*coords[v], z))
            column[v].append((z, vertex))
            for _, face in group:
                lifted[(face, v)] = vertex
    outline_vertices = {v for ring in outline_rings for v in ring}
    ground = {v: mesh.vertex((*coords[v], base)) for v in outline_vertices}
    for v in outline_vertices:
        column[v] = [(base, ground[v])] + column.get(v, [])
    where = {vertex: v for v, entries in column.items() for _, vertex in entries}
    height_of = {vertex: z for entries in column.values() for z, vertex in entries}

    def fill(ring):
        """Insert, on every vertical edge of a ring, the 3-D vertices standing between its ends."""
        out = []
        for p, q in zip(ring, ring[1:] + ring[:1]):
            out.append(p)
            if where[p] == where[q]:
                lo, hi = sorted((height_of[p], height_of[q]))
                between = [vertex for z, vertex in column[where[p]] if lo < z < hi]
                out.extend(between if height_of[q] > height_of[p] else between[::-1])
        return out

    for face, rings in enumerate(face_rings):
        ids = np.array([lifted.get((face, v), -1) for v in range(len(coords))])
        mesh.add(ids[_orient(_triangulate(rings, coords), coords, upward=True)], ROOF,
                 [ids[r] for r in rings], face_planes[face])
    bottom = np.array([ground.get(v, -1) for v in range(len(coords))])
    mesh.add(bottom[_orient(_triangulate(outline_rings, coords), coords, upward=False)], GROUND,
             [bottom[r[::-1]] for r in outline_rings])
    for ring in outline_rings:
        for start, end in _straight_runs(ring, coords):
            run = [ring[k % len(ring)] for k in range(start, end + 1)]
            top = []
            for a, b in reversed(list(zip(run[:-1], run[1:]))):
                face = owner[(a, b)]
                top += [lifted[(face, b)], lifted[(face, a)]]
            top = [v for k, v in enumerate(top) if k == 0 or v != top[k - 1]]
            mesh.add_vertical(fill([ground[v] for v in run] + top))
    for (a, b), face in owner.items():
        other = owner.get((b, a))
        if other is None or face > other:
            continue
        ring = [lifted[(face, b)], lifted[(face, a)], lifted[(other, a)], lifted[(other, b)]]
        ring = [v for k, v in enumerate(ring) if v != ring[k - 1]]
        if len(ring) >= 3:
            mesh.add_vertical(fill(ring))


def _assemble(parts: list, planes: np.ndarray, scale: float, same_height: float | None = None, base: float = 0.0):
    """One solid from footprint polygons, each with its roof faces [(plane, polygon, (lowest, highest))], its
    bottom at ``base``:
    continuous (one height per vertex) when ``same_height`` is None, else with steps where faces differ by
    more (see the lifts). A face's heights stay within its range, so a plane cannot spike far from its
    pixels."""
    mesh = _Mesh()
    for polygon, faces_2d in parts:
        coords, outline_rings, face_rings, kept = _plan(polygon, faces_2d, 1e-6 * scale)
        face_planes = [int(faces_2d[index][0]) for index in kept]
        face_ranges = [faces_2d[index][2] for index in kept]
        if same_height is None:
            _lift_continuous(mesh, coords, outline_rings, face_rings, face_planes, planes, face_ranges, base)
        else:
            _lift_stepped(mesh, coords, outline_rings, face_rings, face_planes, planes, face_ranges, same_height,
                          base)
    return mesh.arrays()


def _straight_runs(ring: list, coords: np.ndarray, degrees: float = 1e-4):
    """(start, end) positions of maximal straight stretches of a closed ring (end may pass len(ring))."""
    count = len(ring)
    direction = [np.arctan2(*(coords[ring[(k + 1) % count]] - coords[ring[k]])[::-1]) for k in range(count)]
    straight = [abs((direction[k] - direction[k - 1] + np.pi) % (2 * np.pi) - np.pi) < np.radians(degrees)
                for k in range(count)]  # straight[k]: vertex k sits inside a straight stretch
    first = next((k for k in range(count) if not straight[k]), 0)
    runs, start = [], first
    for step in range(1, count + 1):
        k = (first + step) % count
        if not straight[k] or step == count:
            runs.append((start, first + step))
            start = first + step
    return runs


def _face_range(face: Polygon, heights, mask, pixel_size: float, tolerance: float, lowest: float) -> tuple:
    """The heights a roof face may take: those of its pixels widened by the plane tolerance (so a plane
    cannot spike far above or below where it was seen), and never below ``lowest``."""
    minx, miny, maxx, maxy = face.bounds
    c0, c1 = max(int(minx / pixel_size), 0), min(int(np.ceil(maxx / pixel_size)), mask.shape[1])
    r0, r1 = max(int(-maxy / pixel_size), 0), min(int(np.ceil(-miny / pixel_size)), mask.shape[0])
    xs, ys = pixel_centres(mask.shape, pixel_size)
    inside = shapely.contains_xy(face, xs[r0:r1, c0:c1], ys[r0:r1, c0:c1]) & mask[r0:r1, c0:c1]
    own = heights[r0:r1, c0:c1][inside] if inside.any() else heights[mask]
    return max(float(own.min()) - tolerance, lowest), max(float(own.max()) + tolerance, lowest)


def check_solid_inputs(mask, pixel_size, roof_heights):
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.sum() < 16:
        raise EngineError("the footprint mask is empty or not 2-D (fewer than 16 pixels): nothing to mesh")
    if not pixel_size > 0 or not np.isfinite(pixel_size):
        raise EngineError(f"pixel size must be a positive length per pixel, not {pixel_size}")
    if roof_heights is not None:
        roof_heights = np.asarray(roof_heights)
        if roof_heights.shape != mask.shape:
            raise EngineError(f"roof heights {roof_heights.shape} and mask {mask.shape} differ in size: "
                              f"give one height per mask pixel")
    return mask.astype(bool)


def build_solid(mask, pixel_size: float = 1.0, roof_heights=None, points=None, plane_tolerance: float | None = None,
                outline_tolerance_px: float = 1.5, min_face_share: float = 0.01, roof_steps: bool = True,
                seed: int = 0, base: float = 0.0) -> BuildingSolid:
    """The LoD2 solid of a footprint mask (H, W) and its roof heights.

    ``pixel_size`` is the length of a mask pixel in output units (1: source
    pixels, the GSD: metres). Roof heights come from ``roof_heights`` (H, W),
    the roof's height per pixel, or from ``points`` (N, 3), a building-frame
    cloud. ``plane_tolerance`` (output units) is how far a roof point may lie
    from its face (default: 2 % of the footprint's longer side);
    ``outline_tolerance_px`` how far the outline may be simplified (pixels);
    a roof face must cover ``min_face_share`` of the roof. With ``roof_steps``
    every roof face lies exactly on its plane and faces whose heights differ
    by more than half the plane tolerance where they meet are joined by a vertical
    step; without (or where that fails its check), each vertex takes the
    highest plane meeting there. ``base`` is the height of the solid's bottom (its ground face and the
    walls' foot), in the roof heights' units: 0 for a building on the ground, OSM's ``min_height`` for
    one that starts higher (a roof at or below it is no roof).
    """
    mask = check_solid_inputs(mask, pixel_size, roof_heights)
    warnings = []
    polygons = outline_polygons(mask, pixel_size, outline_tolerance_px)
    if not polygons:
        raise EngineError("the footprint mask has no part large enough to mesh (16 pixels or more)")
    if roof_heights is None:
        if points is None:
            raise EngineError("give the roof heights (a raster) or a point cloud to take them from")
        roof_heights = height_raster(points, mask, pixel_size)
    extent = max(np.ptp(np.concatenate([np.asarray(p.exterior.coords) for p in polygons]), axis=0))
    usable = roof_heights is not None and np.isfinite(np.asarray(roof_heights)[mask]).all()
    median = float(np.median(np.asarray(roof_heights)[mask])) if usable else float("nan")
    if not usable or not median > base:
        # Too few roof points, or none above the base: what the cloud does say is its points' median height.
        lifted = np.asarray(points, dtype=np.float64)[:, 2] if points is not None else np.zeros(0)
        lifted = lifted[np.isfinite(lifted) & (lifted > base)]
        median = float(np.median(lifted)) if len(lifted) else base + 1.0
        warnings.append("too few roof heights over the footprint to fit roof planes")
    else:
        heights, grid, size = fitting_grid(polygons, np.asarray(roof_heights, dtype=np.float64), mask, pixel_size)
        tolerance = PLANE_TOLERANCE_SHARE * extent if plane_tolerance is None else float(plane_tolerance)
        lowest = base + MIN_WALL_SHARE * (median - base)
        fit = fit_planes(heights, grid, size, tolerance, min_face_share, seed=seed)
        if len(fit.planes) and fit.support.sum() < 0.5 * fit.samples:
            warnings.append(f"the roof planes explain only {fit.support.sum() / fit.samples:.0%} of the roof")
        if not len(fit.planes):
            warnings.append("no roof plane could be fitted")
        else:
            try:
                labels = label_pixels(heights, grid, size, fit.planes)
                pairs = _plane_pairs(labels, len(fit.planes))
                parts = [(polygon, [(plane, face, _face_range(face, heights, grid, size, tolerance, lowest))
                                    for plane, face in roof_faces(polygon, fit.planes, pairs, labels, size)])
                         for polygon in polygons]
                # Exactly planar faces with steps where neighbours disagree, or else one height per vertex.
                for same_height in ((tolerance / 2,) if roof_steps else ()) + (None,):
                    solid = BuildingSolid(*_assemble(parts, fit.planes, extent, same_height, base),
                                          fit.planes, warnings)
                    problem = solid_problem(solid)
                    if problem is None:
                        return solid
                warnings.append(f"the planar roof failed its check ({problem})")
            except (ValueError, IndexError, shapely.errors.ShapelyError) as error:
                warnings.append(f"the planar roof could not be built ({type(error).__name__}: {error})")
    warnings.append(f"fell back to a flat roof at the median roof height {median:.4g}")
    flat = np.array([[0.0, 0.0, median]])
    parts = [(polygon, [(0, polygon, (median, median))]) for polygon in polygons]
    solid = BuildingSolid(*_assemble(parts, flat, extent, base=base), flat, warnings, flat_fallback=True)
    problem = solid_problem(solid)
    if problem is not None:
        raise EngineError(f"the footprint could not be meshed ({problem}): check the mask")
    return solid


def solid_heights(solid: BuildingSolid) -> tuple[float, float, float]:
    """(base, eave, top) of a solid: its ground face's height, its lowest roof vertex (where its walls end) and its
    highest."""
    ground = solid.vertices[np.unique(solid.faces[solid.face_kinds == GROUND]), 2]
    roof = solid.vertices[np.unique(solid.faces[solid.face_kinds == ROOF]), 2]
    return float(ground.min()), float(roof.min()), float(roof.max())


def fitting_grid(polygons: list, heights: np.ndarray, mask: np.ndarray, pixel_size: float):
    """(heights, mask, pixel size) to fit the roof planes on: the raster as it is, or for a footprint of fewer than
    FIT_PIXELS pixels resampled onto a grid that many times finer (bilinear, its pixels off the mask filled from the
    nearest first, so the outline does not pull it down), its mask the footprint polygons there. The finer grid
    covers the same frame (x = column * size, y = -row * size)."""
    factor = int(np.ceil(np.sqrt(FIT_PIXELS / max(int(mask.sum()), 1))))
    if factor <= 1:
        return heights, mask, pixel_size
    import cv2
    from scipy import ndimage

    _, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
    filled = heights[rows, cols].astype(np.float32)
    shape = (mask.shape[0] * factor, mask.shape[1] * factor)
    fine = cv2.resize(filled, shape[::-1], interpolation=cv2.INTER_LINEAR).astype(np.float64)
    size = pixel_size / factor
    inside = shapely.contains_xy(unary_union(polygons), *pixel_centres(shape, size))
    return np.where(inside, fine, 0.0), inside, size


def solid_problem(solid: BuildingSolid) -> str | None:
    """Why the triangles are not a closed, consistently outward-oriented body (None when they are).

    Closed and consistent: every directed edge is used once, and its reverse
    once (each edge joins exactly two triangles that turn opposite ways along
    it); outward: the enclosed volume is positive.
    """
    faces = np.asarray(solid.faces, dtype=np.int64)
    if not len(faces):
        return "no faces"
    count = len(solid.vertices)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = edges[:, 0] * count + edges[:, 1]
    if len(np.unique(directed)) != len(directed):
        return "inconsistent winding"
    if not np.isin(edges[:, 1] * count + edges[:, 0], directed).all():
        return "not watertight"
    a, b, c = (solid.vertices[faces[:, k]] for k in range(3))
    if not np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 > 0:
        return "not outward-facing"
    return None


def solid_from_reconstruction(result, roof_heights=None, **options) -> BuildingSolid:
    """The solid of an engine Reconstruction: its mask and units, and its ``roof_heights`` field when it has one
    (the roof network's), else the heights of its cloud; at true size its roof moved exactly onto the eave and
    top the reconstruction states (``settings``), as a batch's solids are onto their records; a surface model's
    roof (``roof_source`` "surface") is kept as measured."""
    if roof_heights is None:
        roof_heights = getattr(result, "roof_heights", None)
    solid = build_solid(result.mask, float(result.units_per_pixel), roof_heights=roof_heights,
                        points=None if roof_heights is not None else result.points, **options)
    stated = getattr(result, "settings", None) or {}
    if stated.get("roof_source") == "surface":
        return solid
    if stated.get("eave_height") is not None and stated.get("top_height") is not None:
        solid = solid.roof_between(float(stated["eave_height"]), float(stated["top_height"]))
    return solid


def save_solid(solid: BuildingSolid, path) -> None:
    """The solid as it is (surfaces and warnings too) in one .npz, written atomically: what a later reader
    (the Blender import) needs without refitting the roof."""
    import io
    import json

    from ..core.files import atomic_path

    surfaces = [{"kind": int(s.kind), "rings": [[int(v) for v in ring] for ring in s.rings], "plane": int(s.plane)}
                for s in solid.surfaces]
    meta = {"surfaces": surfaces, "warnings": list(solid.warnings), "flat_fallback": bool(solid.flat_fallback)}
    buffer = io.BytesIO()
    np.savez(buffer, vertices=solid.vertices, faces=solid.faces, face_kinds=solid.face_kinds,
             face_surfaces=solid.face_surfaces, planes=solid.planes, meta=np.array(json.dumps(meta)))
    with atomic_path(path) as temporary:
        temporary.write_bytes(buffer.getvalue())


def load_solid(path) -> BuildingSolid:
    """A solid written by :func:`save_solid`."""
    import json

    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        return BuildingSolid(data["vertices"], data["faces"], data["face_kinds"], data["face_surfaces"],
                             [Surface(s["kind"], s["rings"], s["plane"]) for s in meta["surfaces"]], data["planes"],
                             meta["warnings"], meta["flat_fallback"])
