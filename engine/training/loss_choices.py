"""The roof trainer's loss choices, without torch: ``python -m engine train-roof --help`` shows them."""

# The squared height loss's default scale: its slope equals L1's at this error in relative height.
SQUARED_HEIGHT_MATCH = 0.1
HEIGHT_LOSSES = ("l1", "squared")
HEIGHT_WEIGHTS = ("even", "rise", "capped-rise")
