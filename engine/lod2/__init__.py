"""LoD2 building solids and their exporters. No bpy, no torch.

Stages, one module each:

- ``outline.outline_polygons``: the footprint mask as simplified polygons, holes and right angles kept;
- ``planes.fit_planes``: the roof heights per pixel and the planes that explain them;
- ``solid.build_solid(mask, pixel_size, roof_heights=None, points=None, ...)`` -> ``BuildingSolid``
  (``solid.solid_from_reconstruction(result)`` for an engine Reconstruction): walls, roof faces, ground;
- ``export.write_mesh(solid, path)`` (.obj / .ply / .glb, face labels kept) and
  ``export.write_merged_glb({name: solid}, path)`` for a block;
- ``cityjson.write_cityjson({name: solid}, path, units=...)``: CityJSON 2.0, LoD2 Solids with semantic surfaces.
"""
