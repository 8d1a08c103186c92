"""Points sampled uniformly by area from an object's evaluated mesh, inside Blender (Geometry Nodes).

A temporary Geometry Nodes modifier runs *Distribute Points on Faces*
(random, seeded) at a density that gives about 15 % more points than asked;
a seeded random subset of exactly the asked count is kept (a random subset of
a uniform sample is uniform) and stored in random order, so any prefix of it
is a uniform sample too.
"""
from __future__ import annotations

import bpy
import numpy as np

OVERSAMPLE = 1.15


def _distribute_group(density: float, seed: int):
    group = bpy.data.node_groups.new("AIM2PC sample points", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    given, result = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    distribute = nodes.new("GeometryNodeDistributePointsOnFaces")
    distribute.distribute_method = "RANDOM"
    distribute.inputs["Density"].default_value = density
    distribute.inputs["Seed"].default_value = seed
    vertices = nodes.new("GeometryNodePointsToVertices")
    links.new(given.outputs[0], distribute.inputs["Mesh"])
    links.new(distribute.outputs["Points"], vertices.inputs["Points"])
    links.new(vertices.outputs["Mesh"], result.inputs[0])
    return group


def evaluated_area(obj) -> float:
    """Surface area of the object with its modifiers, in its local units."""
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    try:
        return float(sum(polygon.area for polygon in mesh.polygons))
    finally:
        evaluated.to_mesh_clear()


def sample_surface(obj, count: int, seed: int) -> np.ndarray:
    """``count`` points (world coordinates, float64) uniform by area over ``obj``'s evaluated surface."""
    area = evaluated_area(obj)
    if area <= 0:
        raise ValueError(f"{obj.name} has no surface area to sample points from")
    seed = int(seed) % (2 ** 31 - 1)
    density = OVERSAMPLE * count / area
    for _ in range(4):
        group = _distribute_group(density, seed)
        modifier = obj.modifiers.new("AIM2PC sample points", "NODES")
        modifier.node_group = group
        try:
            depsgraph = bpy.context.evaluated_depsgraph_get()
            evaluated = obj.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
            mesh.vertices.foreach_get("co", co)
            evaluated.to_mesh_clear()
        finally:
            obj.modifiers.remove(modifier)
            bpy.data.node_groups.remove(group)
        if len(co) // 3 >= count:
            break
        density *= 1.5
    else:
        raise ValueError(f"could not sample {count} points from {obj.name}")
    local = co.reshape(-1, 3)
    chosen = np.random.default_rng(seed).permutation(len(local))[:count]
    matrix = np.array(obj.matrix_world)
    return local[chosen] @ matrix[:3, :3].T + matrix[:3, 3]
