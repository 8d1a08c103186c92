"""The panel's settings, kept per scene as ``scene.aim2pc`` (also those of the datagen sub-panels: one
scene property that saved files and scripts use)."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from ..common.paths import OUTPUT_FOLDER_RULE
from ..common.sun import (height_correction_property, sun_azimuth_property, sun_date_property,
                          sun_elevation_property, sun_time_property)
from ..common.surface import SurfaceInputs
from .steps import OWN_STEPS, checkpoint_steps, step_label

PHOTO_GSD = 0.1  # metres per pixel of a plain photo unless the user says otherwise

DEVICES = (
    ("cpu", "CPU", "Run the engine on the CPU"),
    ("cuda", "CUDA GPU", "Run the engine on an NVIDIA GPU (needs torch with CUDA)"),
)

# The generator's roof types (engine.data.synthetic.ROOFS; the engine is not imported when Blender starts).
ROOF_ITEMS = tuple((roof, roof.capitalize(), f"{roof.capitalize()} roofs") for roof in
                   ("gable", "hip", "flat", "shed", "pyramid", "mansard"))
MESH_METHODS = (
    ("SOLID", "LoD2 Solid", "A closed massing model: vertical walls on the simplified footprint, planar roof faces, "
                            "a ground face; materials ground, wall and roof"),
    ("VOLUME", "Volume", "Geometry Nodes points to volume to mesh over the cloud: a smooth surface, for organic shapes"),
)


def chosen_checkpoint(settings) -> str | None:
    """The panel's checkpoint as an absolute path; None: the bundled default."""
    return bpy.path.abspath(settings.checkpoint.strip()) if settings.checkpoint.strip() else None


def chosen_steps(settings) -> int | None:
    """The panel's Sampler Steps; None: the checkpoint's own."""
    return None if settings.steps == OWN_STEPS else int(settings.steps)


_step_menus: dict = {}  # CheckpointSteps -> its menu items (Blender needs the item strings kept alive)


def step_items(settings, context):
    available = checkpoint_steps(chosen_checkpoint(settings))
    if available is None or not available.menu:
        return ()
    if available not in _step_menus:
        _step_menus[available] = tuple(
            (str(steps), step_label(steps), "The checkpoint's own" if steps == available.own else "", steps)
            for steps in available.supported)
    return _step_menus[available]


def get_step_choice(settings) -> int:
    """The menu shows the steps asked for, or the checkpoint's own."""
    steps = chosen_steps(settings)
    if steps is None:
        available = checkpoint_steps(chosen_checkpoint(settings))
        return available.own if available is not None else 0
    return steps


def set_step_choice(settings, value: int) -> None:
    settings.steps = value


class AIM2PCSettings(SurfaceInputs, bpy.types.PropertyGroup):
    image: StringProperty(name="Aerial Image", subtype="FILE_PATH",
                          description="Top-down aerial photo of the building (JPEG or PNG)")
    mask: StringProperty(name="Building Mask", subtype="FILE_PATH",
                         description="The building's footprint, white on black, at the image's size "
                                     "(empty: found by the roof network)")
    mask_image: PointerProperty(name="Mask Image", type=bpy.types.Image,
                                description="A mask image in Blender (for example the one a reconstruction made, "
                                            "edited in the Image Editor), white on black at the photo's size; "
                                            "used instead of the mask file")
    mask_object: PointerProperty(name="Outline Object", type=bpy.types.Object,
                                 poll=lambda self, obj: obj.type in {"MESH", "CURVE"},
                                 description="A mesh or curve drawn over the photo plane: its outline, seen from "
                                             "above, is the mask (used instead of the mask image and file)")
    use_gsd: BoolProperty(name="True Size", default=True,
                          description="Build at true size in metres: the GSD of a GeoTIFF or world file, else "
                                      "Metres per Pixel (off: in the image's pixels)")
    gsd: FloatProperty(name="Metres per Pixel", default=PHOTO_GSD, min=1e-4, soft_max=5.0, precision=4,
                       description=f"Ground sampling distance of a plain photo, metres per pixel (default {PHOTO_GSD}: "
                                   f"a typical aerial photo of a house); a GeoTIFF or world file gives its own")
    setup_camera: BoolProperty(name="Set Up Camera and Render", default=False,
                               description="Make the fitted camera the scene's and set the render size to the "
                                           "image's (off: the scene's camera and render settings stay as they are)")
    # Metric heights with True Size (engine.heights.rule.building_heights; 0: the engine's default).
    eave_height: FloatProperty(name="Eave Height", default=0.0, min=0.0, soft_max=100.0, unit="LENGTH",
                               description="Eave height in metres (0: from the storeys, or the default: two storeys)")
    ridge_height: FloatProperty(name="Ridge Height", default=0.0, min=0.0, soft_max=150.0, unit="LENGTH",
                                description="Roof top height in metres (0: the eave plus a typical roof)")
    storeys: IntProperty(name="Storeys", default=0, min=0, soft_max=40,
                         description="Number of storeys, 3 m each (0: the eave height, or the default)")
    # The sun when the photo was taken: heights read from the building's shadow (engine.heights.shadows).
    sun_elevation: sun_elevation_property("photo", "the heights are read from the building's shadow")
    sun_azimuth: sun_azimuth_property(", image up", "the shadow")
    sun_date: sun_date_property("photo")
    sun_time: sun_time_property()
    height_correction: height_correction_property()
    points: IntProperty(name="Points", default=10000, min=16, soft_min=1000, max=200000, soft_max=50000,
                        description="Number of points in the reconstructed cloud")
    steps: IntProperty(name="Sampler Steps", default=OWN_STEPS, min=OWN_STEPS, soft_max=1000,
                       description="Reverse diffusion steps from the start (0: the start alone; -1: the "
                                   "checkpoint's own); the checkpoint says which it can take")
    # The same setting as a menu of the steps the checkpoint can take, where they are few (the shipped one: 0, 1).
    step_choice: EnumProperty(name="Sampler Steps", items=step_items, get=get_step_choice, set=set_step_choice,
                              description="Reverse diffusion steps from the start, as many as the checkpoint takes")
    seed: IntProperty(name="Seed", default=0, min=0, description="Random seed of the sampler")
    device: EnumProperty(name="Device", items=DEVICES, default="cpu")
    make_mesh: BoolProperty(name="Mesh the Result", default=False,
                            description="Also add a mesh of the building (see Mesh Method)")
    mesh_method: EnumProperty(name="Mesh Method", items=MESH_METHODS, default="SOLID")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH",
                               description="A trained engine checkpoint (.pt); empty: the bundled default")
    # Training data export (dataset.py)
    export_folder: StringProperty(name="Folder", subtype="DIR_PATH", default="",
                                  description="Where to write the RoofGraphDataset-layout training data (empty: "
                                              f"{OUTPUT_FOLDER_RULE.format(name='aim2pc_dataset')})")
    export_gsd: FloatProperty(name="Metres per Pixel", default=0.05, min=1e-4, soft_max=1.0, precision=4,
                              description="Ground sampling distance of the rendered aerial images")
    export_margin: IntProperty(name="Margin", default=16, min=0, soft_max=200, subtype="PIXEL",
                               description="Pixels of surroundings around the footprint")
    export_samples: IntProperty(name="Samples", default=16, min=1, soft_max=1024,
                                description="Cycles samples of each rendered aerial image")
    export_points: IntProperty(name="Points", default=10000, min=16, soft_max=50000,
                               description="Points sampled from each exported building's surface")
    # Generate Dataset (datagen/)
    generate_folder: StringProperty(name="Folder", subtype="DIR_PATH", default="",
                                    description="Where to write the generated buildings, a re-run resumes (empty: "
                                                f"{OUTPUT_FOLDER_RULE.format(name='aim2pc_synthetic')})")
    generate_count: IntProperty(name="Buildings", default=100, min=1, soft_max=10000,
                                description="How many procedural buildings the folder should hold")
    generate_seed: IntProperty(name="Seed", default=0, min=0, description="The same seed gives the same buildings")
    generate_workers: IntProperty(name="Workers", default=1, min=1, soft_max=16,
                                  description="Separate Blender processes rendering side by side")
    generate_roofs: EnumProperty(name="Roofs", options={"ENUM_FLAG"}, items=ROOF_ITEMS,
                                 default={item[0] for item in ROOF_ITEMS},
                                 description="Roof types to draw from")
    generate_gsd_min: FloatProperty(name="Min m/px", default=0.05, min=0.005, soft_max=1.0, precision=3,
                                    description="Smallest ground sampling distance of the rendered views")
    generate_gsd_max: FloatProperty(name="Max m/px", default=0.5, min=0.005, soft_max=1.0, precision=3,
                                    description="Largest ground sampling distance of the rendered views")
    generate_points: IntProperty(name="Points", default=10000, min=16, soft_max=50000,
                                 description="Points sampled from each building's surface")
    generate_samples: IntProperty(name="Samples", default=16, min=1, soft_max=1024,
                                  description="Cycles samples of each rendered view (no denoiser)")
