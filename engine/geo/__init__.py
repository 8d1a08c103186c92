"""True size and place: georeferenced orthophotos, footprints and their CRS. No bpy here.

- ``orthophoto.read_orthophoto(path)`` -> ``Orthophoto``: a GeoTIFF, or a PNG/JPEG with a world file,
  as 8-bit RGB with its affine transform, CRS and ground sampling distance.
- ``footprints.read_footprints(path, ...)`` -> ``Footprint`` list, reprojected to the image's CRS;
  ``footprints.rasterise`` draws one (holes kept) as a mask.

Heights in metres are ``engine.heights``.
"""
