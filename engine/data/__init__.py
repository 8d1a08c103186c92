"""Data for training: the dataset builder (``prepare``), its reader (``dataset``) and the Blender
generator's synthetic buildings without bpy (``synthetic``)."""
