"""AIM2PC's torch engine: aerial image + building mask -> building point cloud and LoD2 solid. No bpy here.

Where things are:

- ``pipeline``: ``ReconstructionPipeline`` (roof network -> start -> refinement) and ``reconstruct(image, ...)``;
- ``batch``: ``run_batch(image, footprints, out, ...)``, a georeferenced city block;
- ``settings``: the options of every entry point, each with its flag, help and check; ``errors``: ``EngineError``;
- ``core/``: files, camera and frames, images, masks (numpy and OpenCV only);
- ``nets/``: the networks, their configurations and checkpoints (torch);
- ``diffusion/``: noise schedules and samplers;
- ``roof/``: the start's roof (the hip prior), what the roof network reads, the roof's truth;
- ``heights/``: a building's heights in metres: the rule, the sun, the shadow, the lean, the roof's rise, the
  learned correction;
- ``geo/``: orthophotos, footprints and their CRS;
- ``lod2/``: outline, roof planes, the solid, its exports and CityJSON;
- ``data/``: the dataset builder, its reader, sensor degradations, real tiles, the synthetic buildings;
- ``training/``: the trainers' shared loop and settings, evaluation and metrics;
- ``cli/``: ``python -m engine reconstruct | prepare | train | evaluate | train-roof | segment | batch``.

Every module, in one table: docs/cli.md, "Where things are".

Modules import each other relatively, so the package also works as
``<extension>.engine`` inside the installed Blender extension.
"""
