"""AIM2PC's torch engine: aerial image + building mask -> building point cloud. No bpy here.

Public entry points (each module's own docstring says more):

- ``engine.pipeline.reconstruct(image, mask, checkpoint=None, ...)`` -> ``Reconstruction``
- ``engine.prepare.prepare_dataset(source, out, ...)`` -> summary dict
- ``engine.train.run_training(data, config_name, out, ...)``
- ``engine.evaluate.evaluate(data, checkpoint, ...)`` -> metrics dict
- ``engine.data.synthetic.sample_spec(seed, options)`` -> ``BuildingSpec`` (the Blender generator's buildings)
- ``engine.geometry.mesh.build_solid(mask, pixel_size, roof_heights=None, points=None)`` -> LoD2 ``BuildingSolid``;
  ``engine.geometry.export.write_mesh`` / ``write_merged_glb``, ``engine.geometry.cityjson.write_cityjson``
- ``engine.metrics.cloud_metrics(predicted, truth)``; ``engine.io.write_ply`` / ``read_ply`` / ``load_model``
- ``engine.batch.run_batch(image, footprints, out, ...)`` -> manifest dict (a georeferenced city block)
- ``engine.geo``: metric heights (``heights.building_heights``), orthophotos, footprints and their CRS
- ``python -m engine reconstruct | prepare | train | evaluate | batch`` (``engine.cli``)

Modules import each other relatively, so the package also works as
``<extension>.engine`` inside the installed Blender extension.
"""
