"""Build a reconstruction into the scene: cloud, optional mesh, fitted camera, photo on the ground.

Everything goes in one new collection named after the image. The building
frame of the engine (CONVENTIONS.md) is used as Blender's world frame as it
is: x = pixel column, y = minus pixel row, z = height, the origin at the
image's top-left corner on the ground, in source pixels or, with a ground
sampling distance, in metres. So the photo is a plane from (0, 0) to
(W, -H) (times the units per pixel) and the cloud stands on it.

``build`` either creates everything or, when anything fails, removes what it
created and re-raises, so the scene is left as it was.
"""
from __future__ import annotations

import os

import bpy
import numpy as np

from ..common.errors import panel_words
from ..common.georef import read_georeference, same_crs, srid, write_georeference
from ..common.heights import copy_heights
from ..common.scene import (HEIGHT_ATTRIBUTE, Builder, cloud_mesh, ground_plane, height_material, interface_input,
                            light_the_scene, load_image, material_and_output, photo_material, photo_sun,
                            point_radius, points_node_group, set_modifier_input, show_photo_colours,
                            solid_materials, solid_mesh, unique_name)

IMAGE_SIZE = 224.0  # the engine's letterbox square (engine.core.camera.IMAGE_SIZE)
FOCAL = 224.0  # engine.core.camera's FOCAL: orthographic gain F / tz pixels per normalised unit


def camera_pose(result):
    """Blender camera (centre x, centre y, ortho_scale) in the building frame from the engine's fitted camera.

    The pose is AIM2PC's Algorithm 1 fitted to the reconstructed cloud and the
    mask (``result.fitted_camera``). The engine's orthographic camera t
    (normalised frame) looks at building
    point centroid + radius * t[:2], magnifying F / t_z letterbox pixels per
    normalised unit; the 224-pixel letterbox square spans max(W, H) source
    pixels, so Blender's ortho_scale (the larger side) is 224 * t_z * radius / F.
    Falls back to the image-centred camera when the result has no usable camera.
    """
    width, height = result.image_size
    units = float(result.units_per_pixel)
    fallback = (width / 2.0 * units, -height / 2.0 * units, max(width, height) * units)
    camera = getattr(result, "fitted_camera", None)
    if camera is None:
        return fallback
    t = np.asarray(camera, dtype=np.float64).reshape(-1)
    centroid = np.asarray(result.centroid, dtype=np.float64).reshape(-1)
    radius = float(result.radius)
    if t.size != 3 or not np.all(np.isfinite(t)) or t[2] <= 0 or not radius > 0:
        return fallback
    x, y = centroid[0] + radius * t[0], centroid[1] + radius * t[1]
    return x, y, IMAGE_SIZE * t[2] * radius / FOCAL


def _set_resolution_mode(node, menu_value: str, enum_value: str) -> None:
    """Voxel size mode: a menu socket from Blender 4.5/5.0, a node property before."""
    socket = node.inputs.get("Resolution Mode")
    if socket is not None:
        socket.default_value = menu_value
    else:
        node.resolution_mode = enum_value


def surface_node_group(builder: Builder, name: str, voxel: float, radius: float):
    """Mesh vertices -> points -> volume -> mesh, with the height stored again (inputs to tweak)."""
    tree = builder.keep(bpy.data.node_groups.new(name, "GeometryNodeTree"))
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    interface_input(tree, "Voxel Size", "NodeSocketFloat", voxel, 1e-6)
    interface_input(tree, "Radius", "NodeSocketFloat", radius, 0.0)
    interface_input(tree, "Threshold", "NodeSocketFloat", 0.3, 0.0)
    interface_input(tree, "Adaptivity", "NodeSocketFloat", 0.0, 0.0)
    interface_input(tree, "Material", "NodeSocketMaterial")
    nodes, links = tree.nodes, tree.links
    group_in = nodes.new("NodeGroupInput")
    group_in.location = (-900, 0)
    to_points = nodes.new("GeometryNodeMeshToPoints")
    to_points.location = (-700, 0)
    to_volume = nodes.new("GeometryNodePointsToVolume")
    to_volume.location = (-500, 0)
    _set_resolution_mode(to_volume, "Size", "VOXEL_SIZE")
    to_volume.inputs["Density"].default_value = 1.0
    to_mesh = nodes.new("GeometryNodeVolumeToMesh")
    to_mesh.location = (-300, 0)
    _set_resolution_mode(to_mesh, "Grid", "GRID")
    position = nodes.new("GeometryNodeInputPosition")
    position.location = (-300, -250)
    separate = nodes.new("ShaderNodeSeparateXYZ")
    separate.location = (-100, -250)
    store = nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type = "FLOAT"
    store.domain = "POINT"
    store.inputs["Name"].default_value = HEIGHT_ATTRIBUTE
    store.location = (-100, 0)
    smooth = nodes.new("GeometryNodeSetShadeSmooth")
    smooth.location = (100, 0)
    links.new(group_in.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(to_points.outputs["Points"], to_volume.inputs["Points"])
    links.new(group_in.outputs["Voxel Size"], to_volume.inputs["Voxel Size"])
    links.new(group_in.outputs["Radius"], to_volume.inputs["Radius"])
    links.new(to_volume.outputs["Volume"], to_mesh.inputs["Volume"])
    links.new(group_in.outputs["Threshold"], to_mesh.inputs["Threshold"])
    links.new(group_in.outputs["Adaptivity"], to_mesh.inputs["Adaptivity"])
    links.new(to_mesh.outputs["Mesh"], store.inputs["Geometry"])
    links.new(position.outputs["Position"], separate.inputs["Vector"])
    links.new(separate.outputs["Z"], store.inputs["Value"])
    # Set Shade Smooth's sockets are "Geometry" in 4.2 and "Mesh" in 5.0: use their positions.
    links.new(store.outputs["Geometry"], smooth.inputs[0])
    material_and_output(tree, group_in, smooth.outputs[0], material_x=300, output_x=500)
    return tree


MASK_LIFT = 0.002  # the mask plane's height above the photo, as a share of the photo's longer side


def mask_image(builder: Builder, name: str, mask: np.ndarray):
    """The mask the engine used as a packed Blender image (white on black), saved with the .blend."""
    height, width = mask.shape
    image = builder.keep(bpy.data.images.new(name, width, height, alpha=False))
    grey = np.where(mask[::-1], 1.0, 0.0).astype(np.float32)  # Blender's rows start at the bottom
    rgba = np.concatenate([np.repeat(grey[..., None], 3, axis=2), np.ones((height, width, 1), np.float32)], axis=2)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    return image


def place_on_georeference(scene, collection, crs, corner) -> None:
    """Georeference ``scene`` for a result whose frame starts at ``corner`` (CRS x, y), moving the result
    onto an origin the scene already has; the keys are written last, all three, so a refusal changes none."""
    current = read_georeference(scene)
    if current.crs is not None and not same_crs(current.crs, crs):
        raise ValueError(f"the scene is georeferenced in {current.crs} but the image is in {srid(crs)}: "
                         f"reconstruct it in another scene")
    origin = current.origin if current.crs is not None and current.origin is not None else corner
    for obj in collection.objects:
        obj.location.x += corner[0] - origin[0]
        obj.location.y += corner[1] - origin[1]
    write_georeference(scene, crs, origin)


def build(scene, result, image_path: str, *, make_mesh: bool = False, name: str | None = None,
          set_scene_camera: bool = False, solid=None, georeference=None, at_altitude: bool = False) -> dict:
    """Build ``result`` (an engine Reconstruction) into ``scene``; returns the created objects by role.

    With ``make_mesh``, the mesh is ``solid`` (the engine's LoD2 BuildingSolid, its roof textured with the
    photo) when given, else the Geometry Nodes volume mesh of the cloud. The fitted camera is always made;
    only ``set_scene_camera`` makes it the scene's and sets the render size to the image's.
    ``georeference`` (crs, top-left corner) of a GeoTIFF or world-file image georeferences the scene as a
    block does (``common.georef``): a scene without one takes the image's corner as its origin, one in the
    same CRS keeps its origin and the result is moved onto it, one in another CRS is refused. With
    ``at_altitude``, everything stands at the building's ground altitude (the result's ``base_altitude``, from a
    surface model's terrain) where it is known."""
    builder = Builder()
    name = unique_name(name or os.path.splitext(os.path.basename(image_path))[0] or "AIM2PC")
    points = np.asarray(result.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.all(np.isfinite(points)):
        raise ValueError("the reconstruction has no finite points to build")
    width, height = (int(v) for v in result.image_size)
    units = float(result.units_per_pixel)
    try:
        collection = builder.keep(bpy.data.collections.new(name))
        image = load_image(builder, image_path)

        heights = points[:, 2]
        low, high = min(0.0, float(heights.min())), float(heights.max())
        radius = point_radius(points)
        height_mat = height_material(builder, f"{name} height", low, high)

        mesh = cloud_mesh(builder, f"{name} cloud", points)
        cloud = builder.keep(bpy.data.objects.new(f"{name} cloud", mesh))
        group = points_node_group(builder, f"{name} points", radius)
        modifier = cloud.modifiers.new("AIM2PC Points", "NODES")
        modifier.node_group = group
        set_modifier_input(modifier, group, "Radius", radius)
        set_modifier_input(modifier, group, "Material", height_mat)
        cloud.data.materials.append(height_mat)
        cloud["aim2pc_units_per_pixel"] = units
        cloud["aim2pc_image"] = image_path
        for key, value in (getattr(result, "settings", None) or {}).items():
            if isinstance(value, (int, float, str)) and not isinstance(value, bool):
                cloud[f"aim2pc_{key}"] = panel_words(value) if key == "height_reason" else value
        collection.objects.link(cloud)
        objects = {"collection": collection, "cloud": cloud, "image": image}

        if make_mesh and solid is not None:
            photo_frame = (0.0, -height * units, width * units, height * units)  # the photo plane's extent
            surface = builder.keep(bpy.data.objects.new(f"{name} mesh", solid_mesh(
                builder, f"{name} mesh", [(solid, (0.0, 0.0))], solid_materials(builder, f"{name} mesh", image),
                photo_frame)))
            copy_heights(cloud, surface)  # the same building: Set Building Heights moves both
            surface["aim2pc_roof_planes"] = int(len(solid.planes))
            surface["aim2pc_flat_fallback"] = bool(solid.flat_fallback)
            if solid.warnings:
                surface["aim2pc_warnings"] = "; ".join(solid.warnings)
            collection.objects.link(surface)
            objects["mesh"] = surface
        elif make_mesh:
            extent = float(np.ptp(points, axis=0).max()) or 1.0
            voxel = extent / 120.0
            surface = builder.keep(bpy.data.objects.new(f"{name} mesh", mesh))
            surface_group = surface_node_group(builder, f"{name} surface", voxel, max(2.5 * radius, 1.5 * voxel))
            surface_modifier = surface.modifiers.new("AIM2PC Surface", "NODES")
            surface_modifier.node_group = surface_group
            set_modifier_input(surface_modifier, surface_group, "Material", height_mat)
            collection.objects.link(surface)
            objects["mesh"] = surface

        plane_mat = photo_material(builder, f"{name} photo", image)
        plane = builder.keep(bpy.data.objects.new(f"{name} photo",
                                                  ground_plane(builder, f"{name} photo", width * units,
                                                               height * units, plane_mat)))
        collection.objects.link(plane)
        objects["plane"] = plane

        if getattr(result, "mask", None) is not None:
            # What the engine took as the building, hidden just above the photo: show it to check,
            # edit it in the Image Editor and give it back as the panel's Mask Image.
            used = mask_image(builder, f"{name} mask", np.asarray(result.mask, dtype=bool))
            mask_plane = builder.keep(bpy.data.objects.new(
                f"{name} mask", ground_plane(builder, f"{name} mask", width * units, height * units,
                                             photo_material(builder, f"{name} mask", used))))
            mask_plane.location.z = MASK_LIFT * max(width, height) * units
            mask_plane.hide_viewport = mask_plane.hide_render = True
            mask_plane["aim2pc_mask_source"] = (getattr(result, "settings", None) or {}).get("mask", "given")
            collection.objects.link(mask_plane)
            objects["mask"] = mask_plane

        centre_x, centre_y, ortho_scale = camera_pose(result)
        camera_data = builder.keep(bpy.data.cameras.new(f"{name} camera"))
        camera_data.type = "ORTHO"
        camera_data.ortho_scale = ortho_scale
        camera_data.sensor_fit = "AUTO"
        top = max(float(heights.max()), 0.0)
        lift = max(width, height) * units
        camera_data.clip_start = max(lift * 1e-4, 1e-4)
        camera_data.clip_end = top + 3.0 * lift
        camera_data.show_background_images = True
        background = camera_data.background_images.new()
        background.image = image
        background.alpha = 1.0
        background.frame_method = "FIT"
        background.display_depth = "BACK"
        camera = builder.keep(bpy.data.objects.new(f"{name} camera", camera_data))
        camera.location = (centre_x, centre_y, top + lift)
        camera.rotation_euler = (0.0, 0.0, 0.0)  # looking down -z, image up is +y
        fitted = getattr(result, "fitted_camera", None)
        if fitted is not None:
            # The engine's fit, kept on the object: what the pose came from and how well it fits the mask.
            camera["aim2pc_translation"] = [float(v) for v in np.asarray(fitted).reshape(-1)]
            camera["aim2pc_centroid"] = [float(v) for v in np.asarray(result.centroid).reshape(-1)]
            camera["aim2pc_radius"] = float(result.radius)
            for key, value in (getattr(result, "camera_fit", None) or {}).items():
                camera[f"aim2pc_fit_{key}"] = float(value)
        collection.objects.link(camera)
        objects["camera"] = camera

        altitude = (getattr(result, "settings", None) or {}).get("base_altitude") if at_altitude else None
        for obj in collection.objects if altitude is not None else ():
            obj.location.z += float(altitude)
        scene.collection.children.link(collection)
        # The photo's sun as the reconstruction recorded it (given, or its azimuth solved from the shadow),
        # north being image up (+y).
        lit = light_the_scene(builder, scene, collection,
                              photo_sun((getattr(result, "settings", None) or {}).get("sun")))
        if georeference is not None:
            place_on_georeference(scene, collection, *georeference)
    except BaseException:
        builder.discard()
        raise

    show_photo_colours(scene, lit)
    # Nothing below can fail: asked to, the scene now looks through the fitted camera at the image's resolution.
    if set_scene_camera:
        scene.camera = camera
        scene.render.resolution_x = width
        scene.render.resolution_y = height
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return objects
