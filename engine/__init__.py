"""AIM2PC's torch engine: aerial image + building mask -> building point cloud. No bpy here.

Public entry points (each module's own docstring says more):

- ``engine.pipeline.reconstruct(image, mask, checkpoint=None, ...)`` -> ``Reconstruction``
- ``engine.prepare.prepare_dataset(source, out, ...)`` -> summary dict
- ``engine.train.run_training(data, config_name, out, ...)``
- ``engine.evaluate.evaluate(data, checkpoint, ...)`` -> metrics dict
- ``engine.geometry.mesh.build_solid(mask, pixel_size, roof_heights=None, points=None)`` -> LoD2 ``BuildingSolid``;
  ``engine.geometry.export.write_mesh`` / ``write_merged_glb``, ``engine.geometry.cityjson.write_cityjson``
- ``engine.metrics.cloud_metrics(predicted, truth)``; ``engine.io.write_ply`` / ``read_ply`` / ``load_model``
- ``python -m engine reconstruct | prepare | train | evaluate`` (``engine.cli``)

Modules import each other relatively, so the package also works as
``<extension>.engine`` inside the installed Blender extension.
"""
