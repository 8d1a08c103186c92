"""City blocks: every footprint over a georeferenced orthophoto reconstructed in metres, in one run.

``run_batch(image, footprints, out, ...)`` cuts each footprint's crop with a
margin (as the training crops have), rasterises the footprint as its mask,
reconstructs the crops several at a time (a ``ReconstructionPipeline`` call)
in worker processes, maps each cloud onto its metric heights
(``engine.heights.rule``) and writes, each file atomically:

- ``OUT/buildings/ID.ply``: x, y in the image's CRS minus the block's origin, z above the ground (metres);
- ``OUT/buildings/ID.json``: the building's record (what resume reads), written after its files, with
  their sizes and sha256;
- ``OUT/block.ply`` (local coordinates, a ``building`` index per point) and ``OUT/block.las`` (CRS
  coordinates, the CRS in its header, a ``building`` extra dimension; altitudes where a ground is known);
- with ``--mesh``: the solids as ``OUT/buildings/ID.glb`` and ``OUT/block.glb`` (block frame, +Y up as glTF
  is), and by ``--mesh-formats`` as OBJ (``ID.obj``, ``block.obj``) and PLY (``ID.solid.ply``, ``block.solid.ply``);
- with ``--cityjson``: ``OUT/buildings/ID.city.json``, ``OUT/block.city.json`` (CityJSON 2.0 in the CRS, LoD 1.2
  and 2.2) and ``OUT/block.city.jsonl`` (CityJSONSeq);
- ``OUT/orthophoto.png``: the 8-bit RGB the network saw, for the Blender import;
- ``OUT/manifest.json``: the run (docs/city-blocks.md).

Stage, then commit: a run writes its buildings and block files into
``OUT/.staging`` and moves them into OUT only at its end (the manifest last),
removing the files of buildings it did not do; the output folder is checked
writable before any work. A run that did no building, or that did fewer than
the earlier run in OUT because some failed, commits nothing: it ends with an
EngineError naming the first failure and OUT stays as it was (its staged
buildings stay too, for the next run to resume).

A re-run skips the buildings whose record (staged or in OUT) says done with the
same settings in the same batch (a batch's noise is drawn together, so a
building's cloud depends on its batch-mates) and whose files still match the
record's sizes and checksums; anything else is redone, so an interrupted run
(Ctrl-C, SIGTERM, SIGKILL) loses only the buildings in flight and its resumed
result equals an uninterrupted run's. Under ``torchrun`` each rank takes every
WORLD-th batch of the same deterministic list and rank 0 merges; batches, seeds
and so results are those of a single process.

The package, by stage: ``plan`` (each footprint's windows, once), ``cues`` (the block's sun and view, each
building's heights), ``runner`` (inline, the worker pool, torchrun), ``buildings`` (one batch in a worker),
``store`` (records, resume, staging, commit) and ``writers`` (the files); ``run`` is the orchestration.
"""
from .run import run_batch
from ..settings import BatchSettings as Settings  # what a building's result depends on

__all__ = ["Settings", "run_batch"]
