"""Reconstruct one building from one aerial image: the panel, its settings, the operator, the scene it builds."""
