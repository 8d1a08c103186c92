"""The panel's settings, kept per scene as ``scene.aim2pc``."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

DEVICES = (
    ("cpu", "CPU", "Run the engine on the CPU"),
    ("cuda", "CUDA GPU", "Run the engine on an NVIDIA GPU (needs torch with CUDA)"),
)

MESH_METHODS = (
    ("SOLID", "LoD2 Solid", "A closed massing model: vertical walls on the simplified footprint, planar roof faces, "
                            "a ground face; materials ground, wall and roof"),
    ("VOLUME", "Volume", "Geometry Nodes points to volume to mesh over the cloud: a smooth surface, for organic shapes"),
)


class AIM2PCSettings(bpy.types.PropertyGroup):
    image: StringProperty(name="Aerial Image", subtype="FILE_PATH",
                          description="Top-down aerial photo of the building (JPEG or PNG)")
    mask: StringProperty(name="Building Mask", subtype="FILE_PATH",
                         description="The building's footprint, white on black, at the image's size "
                                     "(empty: automatic, once the engine offers it)")
    use_gsd: BoolProperty(name="True Size", default=False,
                          description="Build at true size in metres from the ground sampling distance")
    gsd: FloatProperty(name="Metres per Pixel", default=0.1, min=1e-4, soft_max=5.0, precision=4,
                       description="Ground sampling distance of the image, metres per pixel")
    points: IntProperty(name="Points", default=10000, min=16, soft_min=1000, max=200000, soft_max=50000,
                        description="Number of points in the reconstructed cloud")
    steps: IntProperty(name="Sampler Steps", default=0, min=0, soft_max=1000,
                       description="Diffusion sampler steps (0: the model's default)")
    seed: IntProperty(name="Seed", default=0, min=0, description="Random seed of the sampler")
    device: EnumProperty(name="Device", items=DEVICES, default="cpu")
    make_mesh: BoolProperty(name="Mesh the Result", default=False,
                            description="Also add a mesh of the building (see Mesh Method)")
    mesh_method: EnumProperty(name="Mesh Method", items=MESH_METHODS, default="SOLID")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH",
                               description="A trained engine checkpoint (.pt); empty: the bundled default")
    # Training data export (dataset.py)
    export_folder: StringProperty(name="Folder", subtype="DIR_PATH", default="//aim2pc_dataset/",
                                  description="Where to write the RoofGraphDataset-layout training data")
    export_gsd: FloatProperty(name="Metres per Pixel", default=0.05, min=1e-4, soft_max=1.0, precision=4,
                              description="Ground sampling distance of the rendered aerial images")
    export_margin: IntProperty(name="Margin", default=16, min=0, soft_max=200, subtype="PIXEL",
                               description="Pixels of surroundings around the footprint")
    export_samples: IntProperty(name="Samples", default=16, min=1, soft_max=1024,
                                description="Cycles samples of each rendered aerial image")


CLASSES = (AIM2PCSettings,)


def register() -> None:
    bpy.types.Scene.aim2pc = PointerProperty(type=AIM2PCSettings)


def unregister() -> None:
    if hasattr(bpy.types.Scene, "aim2pc"):
        del bpy.types.Scene.aim2pc
