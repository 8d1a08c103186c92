"""Data made or read for training: today the synthetic buildings of the Blender generator (``synthetic``)."""
