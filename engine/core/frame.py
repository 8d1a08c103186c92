"""The building frame and the dataset's heights in it.

The building frame is x = column, y = -row, z = height, in source pixels of
the crop. The RoofGraphDataset builds every building with walls up to
``EAVE_HEIGHT`` and roofs up to ``RIDGE_HEIGHT`` in those units
(docs/conventions.md): a constant of the dataset, not of the world, which
``engine.heights.rule`` maps onto each building's heights in metres.
"""

EAVE_HEIGHT = 75.0
RIDGE_HEIGHT = 145.0
