"""Training data made in headless Blender: procedural buildings, rendered views and masks, sampled points.

- ``scene``: a building and its surroundings built from an ``engine.data.synthetic.BuildingSpec``;
- ``render``: the aerial view and the building's mask pass with Cycles on the CPU;
- ``sampling``: points uniform by area from the evaluated mesh (Geometry Nodes);
- ``layout``: every file of one building, for generated and modelled buildings alike;
- ``cli``: ``python -m aim2pc_addon.datagen`` (workers, resume, failure records).
"""
