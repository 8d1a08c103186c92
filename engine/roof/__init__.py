"""The roof: the start the refinement works from, what the roof network reads, and the truth it learns.

- ``prior``: buildings from a mask alone (the flat baseline, the hip rule) and ``BuildingPrior``, the
  extrusion of a mask and roof field that the reverse process starts from, with its frame and camera;
- ``reading``: what the roof network reads from a photo (``centre_buildings``: the mask of the building at
  its centre, at the photo's pixels, in two reads; ``read_roofs``: the relative roof field) and its
  source-resolution forms;
- ``truth``: the true roof height and downhill direction per letterboxed pixel, rasterised from a mesh.

The network itself is ``engine.nets.roofnet``; its training ``engine.training.roofnet``.
"""
