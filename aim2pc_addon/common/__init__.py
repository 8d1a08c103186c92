"""What every feature of the add-on shares: the engine bridge, its packages, jobs, preferences, the
georeference, error wording, panel and scene-building helpers."""
