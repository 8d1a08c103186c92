"""AIM2PC's torch engine: aerial image + building mask -> building point cloud and LoD2 solid. No bpy here.

Where things are:

- ``pipeline``: ``ReconstructionPipeline`` (roof network -> start -> refinement) and ``reconstruct(image, ...)``;
- ``batch``: ``run_batch(image, footprints, out, ...)``, a georeferenced city block;
- ``core/``: files, camera and frames, images, masks (numpy and OpenCV only);
- ``nets/``: the networks, their configurations and checkpoints (torch);
- ``diffusion/``: noise schedules and samplers;
- ``roof/``: the start's roof (the hip prior), what the roof network reads, the roof's truth;
- ``geo/``: orthophotos, footprints, metric heights and CRS;
- ``lod2/``: outline, roof planes, the solid, its exports and CityJSON;
- ``data/``: the dataset builder, its reader, the synthetic buildings;
- ``training/``: the trainers, evaluation and metrics;
- ``cli/``: ``python -m engine reconstruct | prepare | train | evaluate | train-roof | segment | batch``.

Modules import each other relatively, so the package also works as
``<extension>.engine`` inside the installed Blender extension.
"""
