"""Building heights in Blender: the active building's heights and their source shown, and set by hand."""
