"""Scene building that every feature shares: datablocks made so a failure removes exactly them, the photo,
height and LoD2 materials (roofs textured with the photo seen from above), the points node group, cloud
meshes, LoD2 solid meshes, ground planes, and one sun (the photo's) and a sky for a scene that has neither.

Blender's world frame is the engine's building frame (CONVENTIONS.md): x = pixel column, y = minus pixel
row, z = height, in source pixels or metres.
"""
from __future__ import annotations

import math
import os

import bpy
import numpy as np

HEIGHT_ATTRIBUTE = "height"

# A perceptual ramp (viridis, sRGB) for the height material.
RAMP = ((0.0, (0.267, 0.005, 0.329)), (0.25, (0.229, 0.322, 0.546)), (0.5, (0.128, 0.567, 0.551)),
        (0.75, (0.369, 0.789, 0.383)), (1.0, (0.993, 0.906, 0.144)))


def srgb_to_linear(c: float) -> float:
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def point_radius(points: np.ndarray) -> float:
    """A display radius from the mean spacing of points over the cloud's bounding box surface."""
    extent = np.ptp(points, axis=0) if len(points) else np.ones(3)
    ex, ey, ez = (max(float(v), 1e-6) for v in extent)
    area = 2.0 * ex * ey + 2.0 * (ex + ey) * ez
    return 0.3 * math.sqrt(area / max(len(points), 1))


class Builder:
    """Creates datablocks and remembers them, so a failure can remove exactly what it made."""

    def __init__(self):
        self.created: list = []

    def keep(self, datablock):
        self.created.append(datablock)
        return datablock

    def discard(self) -> None:
        alive = []
        for datablock in self.created:
            try:
                datablock.name
            except ReferenceError:
                continue
            alive.append(datablock)
        if alive:
            bpy.data.batch_remove(alive)
        self.created.clear()


def find_image(path: str):
    wanted = os.path.normcase(os.path.abspath(path))
    for image in bpy.data.images:
        if image.filepath and os.path.normcase(os.path.abspath(bpy.path.abspath(image.filepath))) == wanted:
            return image
    return None


def load_image(builder: Builder, path: str):
    image = find_image(path)
    if image is None:
        image = builder.keep(bpy.data.images.load(path, check_existing=False))
        # A photo's pixels are display colours: a 16-bit or float file would otherwise be read as linear.
        image.colorspace_settings.name = "sRGB"
    if tuple(image.size) == (0, 0):
        raise ValueError(f"Blender cannot read the image {path}")
    return image


def enable_nodes(material) -> None:
    """Node trees on for a material or world: always on from Blender 5.0, where even reading the flag warns."""
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True


def height_material(builder: Builder, name: str, low: float, high: float):
    material = builder.keep(bpy.data.materials.new(name))
    enable_nodes(material)
    tree = material.node_tree
    bsdf = next(node for node in tree.nodes if node.bl_idname == "ShaderNodeBsdfPrincipled")
    attribute = tree.nodes.new("ShaderNodeAttribute")
    attribute.attribute_type = "GEOMETRY"
    attribute.attribute_name = HEIGHT_ATTRIBUTE
    attribute.location = (-900, 300)
    remap = tree.nodes.new("ShaderNodeMapRange")
    remap.location = (-700, 300)
    remap.inputs["From Min"].default_value = low
    remap.inputs["From Max"].default_value = high if high > low else low + 1.0
    remap.label = "Height range"
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.location = (-500, 300)
    elements = ramp.color_ramp.elements
    while len(elements) < len(RAMP):
        elements.new(0.5)
    for element, (position, colour) in zip(elements, RAMP):
        element.position = position
        element.color = (*[srgb_to_linear(c) for c in colour], 1.0)
    tree.links.new(attribute.outputs["Fac"], remap.inputs["Value"])
    tree.links.new(remap.outputs["Result"], ramp.inputs["Fac"])
    tree.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    tree.links.new(ramp.outputs["Color"], bsdf.inputs["Emission Color"])
    bsdf.inputs["Emission Strength"].default_value = 0.35
    bsdf.inputs["Roughness"].default_value = 0.6
    material.diffuse_color = (*[srgb_to_linear(c) for c in RAMP[2][1]], 1.0)  # Solid mode
    return material


PHOTO_GLOW = 0.3  # of the photo's own colour: a photo plane or roof reads in any light


def photo_material(builder: Builder, name: str, image, emission: float = PHOTO_GLOW, roughness: float = 1.0):
    """The image through the mesh's UV map, glowing a little (``emission``) so a photo plane reads in any light."""
    material = builder.keep(bpy.data.materials.new(name))
    enable_nodes(material)
    tree = material.node_tree
    bsdf = next(node for node in tree.nodes if node.bl_idname == "ShaderNodeBsdfPrincipled")
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.extension = "EXTEND"
    texture.location = (-500, 300)
    tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    tree.links.new(texture.outputs["Color"], bsdf.inputs["Emission Color"])
    bsdf.inputs["Emission Strength"].default_value = emission
    bsdf.inputs["Roughness"].default_value = roughness
    return material


def interface_input(tree, name: str, socket_type: str, default=None, minimum=None):
    socket = tree.interface.new_socket(name, in_out="INPUT", socket_type=socket_type)
    if default is not None:
        socket.default_value = default
    if minimum is not None:
        socket.min_value = minimum
    return socket


def material_and_output(tree, group_in, geometry, material_x: float, output_x: float) -> None:
    """A node group's end: ``geometry`` (an output socket) takes the group's Material input and is the group's
    Geometry output."""
    set_material = tree.nodes.new("GeometryNodeSetMaterial")
    set_material.location = (material_x, 0)
    group_out = tree.nodes.new("NodeGroupOutput")
    group_out.location = (output_x, 0)
    tree.links.new(geometry, set_material.inputs["Geometry"])
    tree.links.new(group_in.outputs["Material"], set_material.inputs["Material"])
    tree.links.new(set_material.outputs["Geometry"], group_out.inputs["Geometry"])


def points_node_group(builder: Builder, name: str, radius: float):
    """Mesh vertices -> points of a set radius with a material (inputs: Radius, Material)."""
    tree = builder.keep(bpy.data.node_groups.new(name, "GeometryNodeTree"))
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    interface_input(tree, "Radius", "NodeSocketFloat", radius, 0.0)
    interface_input(tree, "Material", "NodeSocketMaterial")
    nodes, links = tree.nodes, tree.links
    group_in = nodes.new("NodeGroupInput")
    group_in.location = (-500, 0)
    to_points = nodes.new("GeometryNodeMeshToPoints")
    to_points.mode = "VERTICES"
    to_points.location = (-250, 0)
    links.new(group_in.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(group_in.outputs["Radius"], to_points.inputs["Radius"])
    material_and_output(tree, group_in, to_points.outputs["Points"], material_x=0, output_x=250)
    return tree


def set_modifier_input(modifier, tree, name: str, value) -> None:
    for item in tree.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and item.name == name:
            modifier[item.identifier] = value
            return
    raise KeyError(name)


def cloud_mesh(builder: Builder, name: str, points: np.ndarray, heights: np.ndarray | None = None):
    """The points as a mesh's vertices, with the height attribute: ``heights`` above the ground (default: z)."""
    mesh = builder.keep(bpy.data.meshes.new(name))
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(points, dtype=np.float32).ravel())
    attribute = mesh.attributes.new(HEIGHT_ATTRIBUTE, "FLOAT", "POINT")
    attribute.data.foreach_set("value", np.ascontiguousarray(points[:, 2] if heights is None else heights,
                                                             dtype=np.float32))
    mesh.update()
    return mesh


def ground_plane(builder: Builder, name: str, width: float, height: float, material):
    """The photo as a W x H plane, top-left corner at the origin, image rows running down -y."""
    mesh = builder.keep(bpy.data.meshes.new(name))
    mesh.from_pydata([(0.0, 0.0, 0.0), (width, 0.0, 0.0), (width, -height, 0.0), (0.0, -height, 0.0)],
                     [], [(3, 2, 1, 0)])
    uv = mesh.uv_layers.new(name="UVMap")
    corner_uv = {0: (0.0, 1.0), 1: (1.0, 1.0), 2: (1.0, 0.0), 3: (0.0, 0.0)}  # image top-left is uv (0, 1)
    for loop in mesh.loops:
        uv.data[loop.index].uv = corner_uv[loop.vertex_index]
    mesh.materials.append(material)
    mesh.update()
    return mesh


def unique_name(base: str) -> str:
    if base not in bpy.data.collections:
        return base
    index = 1
    while f"{base}.{index:03d}" in bpy.data.collections:
        index += 1
    return f"{base}.{index:03d}"


# LoD2 solids: a face's kind (engine.lod2.solid.KINDS) is its material slot.
SOLID_KINDS = ("ground", "wall", "roof")
SOLID_COLOURS = {"ground": (0.18, 0.18, 0.18), "wall": (0.72, 0.70, 0.66)}  # linear RGB: dark slab, pale render


def plain_material(builder: Builder, name: str, colour) -> object:
    material = builder.keep(bpy.data.materials.new(name))
    enable_nodes(material)
    bsdf = next(node for node in material.node_tree.nodes if node.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.8
    material.diffuse_color = (*colour, 1.0)
    return material


def roof_material(builder: Builder, name: str, image):
    """The aerial photo as the roof's texture (the photo seen from above), glowing as the photo plane does."""
    material = photo_material(builder, name, image, roughness=0.9)
    material.diffuse_color = (0.55, 0.35, 0.28, 1.0)  # Solid mode: a roof-tile colour
    return material


def solid_materials(builder: Builder, name: str, image) -> list:
    """Ground, wall and roof materials, in the solids' slot order."""
    return [roof_material(builder, f"{name} roof", image) if kind == "roof" else
            plain_material(builder, f"{name} {kind}", SOLID_COLOURS[kind]) for kind in SOLID_KINDS]


def solid_polygons(solid) -> tuple:
    """A solid's faces as Blender polygons: one per planar surface, triangles where a surface has holes or a
    ring that touches itself (Blender's polygons cannot hold those: validate() would drop them); and each
    polygon's kind."""
    def as_polygon(surface) -> bool:
        return len(surface.rings) == 1 and len(set(surface.rings[0])) == len(surface.rings[0])

    polygons, kinds = [], []
    for surface in solid.surfaces:
        if as_polygon(surface):
            polygons.append([int(v) for v in surface.rings[0]])
            kinds.append(int(surface.kind))
    for triangle, kind, owner in zip(solid.faces, solid.face_kinds, solid.face_surfaces):
        if not as_polygon(solid.surfaces[owner]):
            polygons.append([int(v) for v in triangle])
            kinds.append(int(kind))
    return polygons, kinds


def solid_mesh(builder: Builder, name: str, solids, materials, uv_frame, offset=(0.0, 0.0)):
    """LoD2 solids (engine BuildingSolids, each with its vertices shifted by its own (dx, dy) or (dx, dy, dz)) as
    one mesh: slots ground, wall, roof; a 'building' index per face where there are several; the height
    attribute (above each building's ground, whatever its dz);
    UVs from each vertex's x, y in the photo's frame ``uv_frame`` = (left, bottom, width, height) in world
    units, the mesh standing at ``offset`` (so a roof shows the photo seen from above)."""
    vertices, heights, polygons, kinds, owners = [], [], [], [], []
    start = 0
    for number, (solid, shift) in enumerate(solids):
        points = np.asarray(solid.vertices, dtype=np.float64)
        heights.append(points[:, 2])
        points = points + np.pad(np.asarray(shift, dtype=np.float64), (0, 3 - len(shift)))
        faces, face_kinds = solid_polygons(solid)
        vertices.append(points)
        polygons += [[v + start for v in face] for face in faces]
        kinds += face_kinds
        owners += [number] * len(faces)
        start += len(points)
    points = np.concatenate(vertices)
    mesh = builder.keep(bpy.data.meshes.new(name))
    mesh.from_pydata(points.tolist(), [], polygons)
    for material in materials:
        mesh.materials.append(material)
    mesh.polygons.foreach_set("material_index", np.asarray(kinds, dtype=np.int32))
    if len(solids) > 1:
        mesh.attributes.new("building", "INT", "FACE").data.foreach_set("value", np.asarray(owners, np.int32))
    height = mesh.attributes.new(HEIGHT_ATTRIBUTE, "FLOAT", "POINT")
    height.data.foreach_set("value", np.ascontiguousarray(np.concatenate(heights), dtype=np.float32))
    left, bottom, width, tall = uv_frame
    corner = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", corner)
    uv = np.column_stack([(points[corner, 0] + offset[0] - left) / width,
                          (points[corner, 1] + offset[1] - bottom) / tall])
    mesh.uv_layers.new(name="UVMap").data.foreach_set("uv", np.ascontiguousarray(uv, dtype=np.float32).ravel())
    mesh.update()
    mesh.validate()
    return mesh


# A level surface with the photo on it renders in the photo's own colours: its glow (PHOTO_GLOW), the sun's
# share (SUN_SHARE, whatever the sun's elevation) and the sky's (about 0.25 at SKY_STRENGTH) add up to about one,
# and a shadow keeps the glow and the sky's, about half.
SUN_SHARE = 0.45
SKY_STRENGTH = 0.06
PHOTO_ANGLE = 1.0  # degrees: the sun's disc is half a degree; a little wider softens the shadows' edges
OVERHEAD_ANGLE = 20.0  # degrees: the unknown sun's disc, wide, so its shadows are soft
PHOTO_VIEW_TRANSFORM = "Standard"  # the display shows the photo's own sRGB colours (AgX and Filmic wash them)


def photo_sun(record: dict | None) -> tuple[float, float] | None:
    """The photo's sun, (azimuth clockwise from north, elevation) in degrees, from a record's ``sun`` (the batch
    manifest's, a reconstruction's settings: given, solved or from the image's metadata); None where either
    angle is not known."""
    azimuth, elevation = (record or {}).get("azimuth_deg"), (record or {}).get("elevation_deg")
    if azimuth is None or elevation is None:
        return None
    return float(azimuth) % 360.0, float(elevation)


def sun_rotation(azimuth: float, elevation: float) -> tuple:
    """A SUN lamp's XYZ Euler rotation (radians) for a sun at ``azimuth`` (degrees clockwise from north, +y)
    and ``elevation``: the lamp's +Z turned onto the direction to the sun, (sin a cos e, cos a cos e, sin e),
    so its light (-Z) falls away from it and shadows point to azimuth + 180°."""
    return (math.radians(90.0 - elevation), 0.0, math.radians(180.0 - azimuth))


def aim_sun(obj, sun: tuple[float, float] | None) -> None:
    """The add-on's sun lamp ``obj`` as the photo's sun (``photo_sun``); unknown, a soft light straight down."""
    lamp = obj.data
    elevation = sun[1] if sun is not None else 90.0  # unknown: straight down, shadows under the buildings
    lamp.energy = SUN_SHARE * math.pi / max(math.sin(math.radians(elevation)), 0.1)  # irradiance, W/m²
    lamp.angle = math.radians(PHOTO_ANGLE if sun is not None else OVERHEAD_ANGLE)
    obj.rotation_euler = sun_rotation(*sun) if sun is not None else (0.0, 0.0, 0.0)
    for key in ("aim2pc_sun_azimuth", "aim2pc_sun_elevation"):
        if key in obj:
            del obj[key]
    if sun is not None:
        obj["aim2pc_sun_azimuth"], obj["aim2pc_sun_elevation"] = sun
    obj["aim2pc_sun"] = "photo" if sun is not None else "overhead"


def light_the_scene(builder: Builder, scene, collection, sun: tuple[float, float] | None = None) -> list:
    """One sun (in ``collection``) where the scene has no light, and a sky where it has no world; what was added.
    The sun is the photo's (``sun`` = (azimuth, elevation), ``photo_sun``), so rendered shadows fall where the
    photo's do; unknown, a soft light straight down. The sky draws no sun disc of its own (one sun, not two).
    A scene's own lighting is left as it is."""
    added = []
    if not any(obj.type == "LIGHT" for obj in scene.objects):
        lamp = builder.keep(bpy.data.lights.new("AIM2PC sun", "SUN"))
        obj = builder.keep(bpy.data.objects.new("AIM2PC sun", lamp))
        aim_sun(obj, sun)
        collection.objects.link(obj)
        added.append(obj)
    if scene.world is None:
        world = builder.keep(bpy.data.worlds.new("AIM2PC sky"))
        enable_nodes(world)
        tree = world.node_tree
        background = next(node for node in tree.nodes if node.bl_idname == "ShaderNodeBackground")
        sky = tree.nodes.new("ShaderNodeTexSky")
        sky.location = (-700, 300)
        sky.sun_disc = False  # the lamp is the one sun
        # The sky's glow as high as the photo's sun (a low default sun tints everything orange).
        sky.sun_elevation = math.radians(sun[1] if sun is not None else 90.0)
        # Seen, the sky is blue; as light, its brightness alone, so grey imagery stays grey.
        neutral = tree.nodes.new("ShaderNodeRGBToBW")
        neutral.location = (-500, 200)
        seen = tree.nodes.new("ShaderNodeLightPath")
        seen.location = (-500, 600)
        mix = tree.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.location = (-250, 300)
        tree.links.new(sky.outputs["Color"], neutral.inputs["Color"])
        socket = {item.identifier: item for item in (*mix.inputs, *mix.outputs)}  # names repeat per data type
        tree.links.new(seen.outputs["Is Camera Ray"], socket["Factor_Float"])
        tree.links.new(neutral.outputs["Val"], socket["A_Color"])
        tree.links.new(sky.outputs["Color"], socket["B_Color"])
        tree.links.new(socket["Result_Color"], background.inputs["Color"])
        background.inputs["Strength"].default_value = SKY_STRENGTH
        scene.world = world
        added.append(world)
    return added


def show_photo_colours(scene, added: list) -> None:
    """A scene the add-on set up itself (it had no world: ``light_the_scene`` added one) shows the photo's own
    colours: the Standard view transform, no look. A scene with its own world keeps its colour management."""
    if scene.world is not None and scene.world in added:
        scene.view_settings.view_transform = PHOTO_VIEW_TRANSFORM
        scene.view_settings.look = "None"
