"""A building's heights in metres: every cue, the rule that decides, and the cloud mapped onto them.

- ``reading``: ``read_heights(HeightWindow, gsd, ...)``, the one call ``reconstruct`` and ``batch`` make with
  what each knows; it consults a cue only where the rule would use it;
- ``rule``: ``building_heights`` (user -> surface model -> attributes -> image -> default), ``Heights``, the
  image's ``ImageReading`` and the mapping of a pixel-height cloud onto them (``metric_points``,
  ``metric_reconstruction``, ``roof_metres``);
- ``surface``: the eave, top and ground altitude inside a footprint from an nDSM, a DSM and DTM, or LiDAR;
- ``sun``: the sun from the user, the time or the image's metadata;
- ``shadows``: the eave and top a building's cast shadow shows (``read_shadow``), the sun's azimuth solved
  from a block's shadows (``image_sun``);
- ``lean``: the roof's offset off its footprint in an off-nadir view, and the view solved from a block;
- ``rise``: the roof's pitch and rise from its faces' shading under the sun;
- ``correction``: the learned correction of the shadow's reading (torch).

Only ``rise`` and ``correction`` use torch, lazily: the rule and the readers run without it.
"""
