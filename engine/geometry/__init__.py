"""Geometry of buildings beyond the cloud: LoD2 solids and their exporters. No bpy, no torch.

- ``mesh.build_solid(mask, pixel_size, roof_heights=None, points=None, ...)`` -> ``BuildingSolid``
  (``mesh.solid_from_reconstruction(result)`` for an engine Reconstruction);
- ``export.write_mesh(solid, path)`` (.obj / .ply / .glb, face labels kept) and
  ``export.write_merged_glb({name: solid}, path)`` for a block;
- ``cityjson.write_cityjson({name: solid}, path, units=...)``: CityJSON 2.0, LoD2 Solids with semantic surfaces;
- ``footprint.outline_polygons`` and ``roof.fit_planes``, the two halves of the mesher.
"""
