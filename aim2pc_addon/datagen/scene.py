"""A procedural building and its surroundings built into a Blender scene from an engine ``BuildingSpec``.

The building is the exact-Boolean union of the spec's convex solids (minus a
flat roof's parapet well), baked into one plain mesh whose coplanar triangles
are merged back into polygons, with a roof and a wall material. Around it: a
textured ground, trees, cars, neighbouring buildings at the crop's edge,
a flat roof's rooftop units (objects of their own, so the mask pass and the
points leave them out), a sun at the spec's azimuth and elevation and a sky.
"""
from __future__ import annotations

import math

import bmesh
import bpy
import numpy as np

from ..common.scene import enable_nodes

ROOF_NORMAL_Z = 0.2  # a face whose normal points up by more than this is roof (as dataset.py labels it)
GROUND_SCALES = {"grass": (18.0, 0.6), "asphalt": (60.0, 0.25), "soil": (9.0, 0.5), "paving": (30.0, 0.35)}
GROUND_BASE = {"grass": (0.13, 0.22, 0.07), "asphalt": (0.12, 0.12, 0.12), "soil": (0.3, 0.22, 0.14),
               "paving": (0.45, 0.42, 0.38)}


def mesh_object(name: str, vertices, faces, collection):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in vertices], [], [tuple(map(int, f)) for f in faces])
    mesh.validate()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def noisy_material(name: str, colour, scale: float, contrast: float):
    """Principled BSDF whose colour varies with a noise texture: tiles, render, grass, asphalt."""
    material = bpy.data.materials.new(name)
    enable_nodes(material)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    shader = nodes.get("Principled BSDF")
    shader.inputs["Roughness"].default_value = 0.8
    noise = nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = scale
    ramp = nodes.new("ShaderNodeValToRGB")
    colour = np.clip(np.asarray(colour, dtype=float), 0, 1)
    ramp.color_ramp.elements[0].color = (*np.clip(colour * (1 - contrast), 0, 1), 1.0)
    ramp.color_ramp.elements[1].color = (*np.clip(colour * (1 + contrast), 0, 1), 1.0)
    links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], shader.inputs["Base Color"])
    return material


COURSE_SHADOW = 0.45  # how much darker the shadowed lower edge of a tile course is
COURSE_SHADOW_SHARE = 0.2  # the share of each course in that shadow
SLOPED_SINE = 0.1  # sin(slope) above which a face has courses (about 6 degrees): flat roofs, parapet tops stay plain
NEIGHBOUR_COURSE_M = 0.35  # a neighbour's sloped roof: a common tile course; its flat roof stays plain


def add_tile_courses(material, course_m: float) -> None:
    """Darken the lower edge of each course of a sloped roof: lines of constant height, one every
    ``course_m`` along the slope, as tile rows and sheet laps look from above. A flat face has none.

    Within a plane the distance along the slope is z / sin(slope), and sin(slope) is the length of the
    normal's horizontal part, so the lines need no per-face data.
    """
    nodes, links = material.node_tree.nodes, material.node_tree.links
    shader = nodes.get("Principled BSDF")
    colour = shader.inputs["Base Color"].links[0].from_socket

    def math_node(operation, *inputs):
        node = nodes.new("ShaderNodeMath")
        node.operation = operation
        for socket, value in zip(node.inputs, inputs):
            if isinstance(value, (int, float)):
                socket.default_value = value
            else:
                links.new(value, socket)
        return node.outputs[0]

    normal = nodes.new("ShaderNodeSeparateXYZ")
    links.new(nodes.new("ShaderNodeNewGeometry").outputs["True Normal"], normal.inputs[0])
    position = nodes.new("ShaderNodeSeparateXYZ")
    links.new(nodes.new("ShaderNodeTexCoord").outputs["Object"], position.inputs[0])
    nz_squared = math_node("POWER", normal.outputs["Z"], 2.0)
    sine = math_node("SQRT", math_node("MAXIMUM", math_node("SUBTRACT", 1.0, nz_squared), 0.0))
    # A face flatter than SLOPED_SINE gets no lines (`sloped` is 0), so the floor only keeps the divisor off 0.
    along = math_node("DIVIDE", position.outputs["Z"],
                      math_node("MULTIPLY", math_node("MAXIMUM", sine, SLOPED_SINE), course_m))
    in_shadow = math_node("LESS_THAN", math_node("FRACT", along), COURSE_SHADOW_SHARE)
    sloped = math_node("GREATER_THAN", sine, SLOPED_SINE)
    on_line = math_node("MULTIPLY", in_shadow, sloped)
    darkening = math_node("SUBTRACT", 1.0, math_node("MULTIPLY", on_line, COURSE_SHADOW))
    shaded = nodes.new("ShaderNodeVectorMath")
    shaded.operation = "SCALE"
    links.new(colour, shaded.inputs[0])
    links.new(darkening, shaded.inputs["Scale"])
    links.new(shaded.outputs[0], shader.inputs["Base Color"])


def plain_material(name: str, colour):
    material = bpy.data.materials.new(name)
    enable_nodes(material)
    material.node_tree.nodes.get("Principled BSDF").inputs["Base Color"].default_value = (*colour, 1.0)
    return material


def assign_roof_and_walls(obj, roof, walls) -> None:
    """Material slot 0 on the walls (and ground face), 1 on upward faces above the ground."""
    mesh = obj.data
    mesh.materials.append(walls)
    mesh.materials.append(roof)
    for polygon in mesh.polygons:
        polygon.material_index = int(polygon.normal.z > ROOF_NORMAL_Z and polygon.center.z > 1e-3)


def solid_objects(solids, name: str, collection) -> list:
    return [mesh_object(f"{name} {i}", vertices, triangles, collection) for i, (vertices, triangles) in enumerate(solids)]


def bake_booleans(base, union: list, subtract: list, collection) -> None:
    """Turn ``base`` into base U union - subtract (exact solver), one plain mesh; the operands are removed."""
    scene = bpy.context.scene
    for operands, operation in ((union, "UNION"), (subtract, "DIFFERENCE")):
        if not operands:
            continue
        group = bpy.data.collections.new(f"{base.name} {operation.lower()}")
        scene.collection.children.link(group)
        for obj in operands:
            collection.objects.unlink(obj)
            group.objects.link(obj)
            obj.hide_render = True
        modifier = base.modifiers.new(operation.lower(), "BOOLEAN")
        modifier.operation, modifier.operand_type, modifier.collection = operation, "COLLECTION", group
        modifier.solver = "EXACT"
    depsgraph = bpy.context.evaluated_depsgraph_get()
    baked = bpy.data.meshes.new_from_object(base.evaluated_get(depsgraph))
    old = base.data
    base.modifiers.clear()
    base.data = baked
    bpy.data.meshes.remove(old)
    for obj in union + subtract:
        group = obj.users_collection[0]
        bpy.data.meshes.remove(obj.data)
        if not group.objects:
            bpy.data.collections.remove(group)
    merge_coplanar(baked)


def merge_coplanar(mesh) -> None:
    """Dissolve the edges between coplanar triangles, so roof planes and walls are single polygons."""
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-5)
    bmesh.ops.dissolve_limit(bm, angle_limit=math.radians(0.01), verts=bm.verts, edges=bm.edges)
    bm.to_mesh(mesh)
    bm.free()
    mesh.update()


def build_building(spec, collection):
    """The spec's building as one mesh object, rotated by its yaw, materials assigned."""
    from ..common.bridge import engine

    synthetic = engine("data.synthetic")
    union, subtract = synthetic.building_solids(spec)
    parts = solid_objects(union, spec.name, collection)
    base, others = parts[0], parts[1:]
    cutters = solid_objects(subtract, f"{spec.name} well", collection)
    bake_booleans(base, others, cutters, collection)
    base.name = spec.name
    base.rotation_euler = (0.0, 0.0, math.radians(spec.yaw_deg))
    roof = noisy_material(f"{spec.name} roof", spec.roof_colour, 40.0, 0.25)
    if spec.course_m > 0:
        add_tile_courses(roof, spec.course_m)
    assign_roof_and_walls(base, roof, noisy_material(f"{spec.name} walls", spec.wall_colour, 8.0, 0.1))
    return base


def add_sun_and_sky(scene, azimuth_deg: float, elevation_deg: float, strength: float = 4.0) -> None:
    """A sun at the azimuth (clockwise from north, +y) and elevation; its light travels along -Z of the lamp."""
    light = bpy.data.lights.new("Sun", "SUN")
    light.energy = strength
    light.angle = math.radians(0.5)
    sun = bpy.data.objects.new("Sun", light)
    sun.rotation_euler = (math.radians(90.0 - elevation_deg), 0.0, math.radians(180.0 - azimuth_deg))
    scene.collection.objects.link(sun)
    world = scene.world or bpy.data.worlds.new("Sky")
    scene.world = world
    enable_nodes(world)
    background = world.node_tree.nodes.get("Background")
    background.inputs["Color"].default_value = (0.45, 0.6, 0.9, 1.0)
    background.inputs["Strength"].default_value = 0.4


BOX_FACES = [(3, 2, 1, 0), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def add_rooftop_plant(spec, collection) -> list:
    """The spec's rooftop units: boxes on the roof inside the parapet, turned with the building."""
    units = []
    for i, (x, y, width, depth, tall, grey) in enumerate(spec.plant):
        box = [(x + sx * width / 2, y + sy * depth / 2, spec.eave_m + z) for z in (0.0, tall)
               for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        unit = mesh_object(f"Plant {i}", box, BOX_FACES, collection)
        unit.rotation_euler = (0.0, 0.0, math.radians(spec.yaw_deg))
        material = plain_material(f"Plant {i}", (grey, grey, grey))
        material.node_tree.nodes.get("Principled BSDF").inputs["Metallic"].default_value = 0.3
        unit.data.materials.append(material)
        units.append(unit)
    return units


def build_surroundings(spec, collection) -> list:
    """Ground, trees, cars, neighbours and rooftop plant; returns the objects (none of them is the building)."""
    from ..common.bridge import engine

    synthetic = engine("data.synthetic")
    crop = spec.crop
    width, height = crop["width"] * spec.gsd_m, crop["height"] * spec.gsd_m
    cx, cy = crop["left"] + width / 2, crop["top"] - height / 2
    reach = max(width, height)  # the ground goes well past the crop, for an off-nadir view
    objects = [mesh_object("Ground", [(cx - reach, cy - reach, 0), (cx + reach, cy - reach, 0),
                                      (cx + reach, cy + reach, 0), (cx - reach, cy + reach, 0)], [(0, 1, 2, 3)],
                           collection)]
    scale, contrast = GROUND_SCALES[spec.ground]
    base = np.asarray(GROUND_BASE[spec.ground]) * np.asarray(spec.ground_colour)
    objects[0].data.materials.append(noisy_material("Ground", base, scale / 10.0, contrast))

    leaves = noisy_material("Leaves", (0.06, 0.16, 0.04), 3.0, 0.4)
    bark = plain_material("Bark", (0.15, 0.1, 0.06))
    for i, (x, y, radius, tall) in enumerate(spec.trees):
        bm = bmesh.new()
        bmesh.ops.create_icosphere(bm, subdivisions=2, radius=radius)
        bmesh.ops.translate(bm, verts=bm.verts, vec=(x, y, tall - radius))
        crown = bpy.data.meshes.new(f"Tree {i}")
        bm.to_mesh(crown)
        bm.free()
        crown.materials.append(leaves)
        objects.append(bpy.data.objects.new(f"Tree {i}", crown))
        collection.objects.link(objects[-1])
        trunk = [(x + dx, y + dy, z) for z in (0.0, tall - radius) for dx, dy in
                 ((-0.15, -0.15), (0.15, -0.15), (0.15, 0.15), (-0.15, 0.15))]
        objects.append(mesh_object(f"Trunk {i}", trunk, [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
                                   collection))
        objects[-1].data.materials.append(bark)
    for i, (x, y, heading, *colour) in enumerate(spec.cars):
        box = [(sx * 2.25, sy * 0.9, z) for z in (0.2, 1.5) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        car = mesh_object(f"Car {i}", box, BOX_FACES, collection)
        car.location = (x, y, 0.0)
        car.rotation_euler = (0.0, 0.0, math.radians(heading))
        material = plain_material(f"Car {i}", colour)
        material.node_tree.nodes.get("Principled BSDF").inputs["Metallic"].default_value = 0.6
        car.data.materials.append(material)
        objects.append(car)
    for i, neighbour in enumerate(spec.neighbours):
        vertices, triangles = synthetic.neighbour_solid(neighbour)
        house = mesh_object(f"Neighbour {i}", vertices, triangles, collection)
        merge_coplanar(house.data)
        colour = (0.35 + 0.1 * (i % 3), 0.3, 0.28)
        roof = noisy_material(f"Neighbour {i} roof", colour, 40.0, 0.2)
        add_tile_courses(roof, NEIGHBOUR_COURSE_M)
        assign_roof_and_walls(house, roof, plain_material(f"Neighbour {i} walls", (0.7, 0.68, 0.62)))
        objects.append(house)
    return objects + add_rooftop_plant(spec, collection)


def build_scene(spec):
    """An empty scene with the spec's building, surroundings, sun and sky; returns the building object."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    collection = scene.collection
    building = build_building(spec, collection)
    build_surroundings(spec, collection)
    add_sun_and_sky(scene, spec.sun_azimuth_deg, spec.sun_elevation_deg)
    bpy.context.view_layer.update()
    return building
