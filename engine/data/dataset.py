"""Reading a prepared dataset (the output of ``python -m engine prepare``).

    data = PreparedDataset("data/roofgraph", split="train")
    sample = data[0]  # dict of numpy arrays: the building's npz plus "name"

Keys of a sample: image uint8 (S, S, 3), mask bool (S, S), sobel float16
(S, S), points float32 (N, 3) in the ground truth's normalised frame,
centroid (3,), radius (source pixels per normalised unit), letterbox
[width, height], prior_centroid, prior_radius, camera_rule (the camera to
train with), camera_orthographic and camera_perspective (fitted to the ground
truth; for diagnostics), roof_height float16 (S, S) and roof_downhill float16
(S, S, 2) (the true roof field, engine.roof.truth), for a generated building
roof_levels [eave, top] in source pixels (engine.data.synthetic.generated_levels), and name (str). ``entry(i)`` gives the building's
index entry (split, size, fitted-camera IoUs).
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..errors import EngineError

SPLITS = ("train", "val")
from .prepare import INDEX_VERSION as LAYOUT_VERSION


class PreparedDataset:
    """The buildings of a prepared dataset folder, optionally one split and the first ``limit`` of them."""

    def __init__(self, root, split: str | None = "train", limit: int | None = None):
        self.root = Path(root)
        index_path = self.root / "index.json"
        if not index_path.is_file():
            raise EngineError(f"{self.root} is not a prepared dataset (no index.json): "
                              f"run `python -m engine prepare --source DATASET --out {self.root}` first")
        try:
            index = json.loads(index_path.read_text())
            buildings = index["buildings"]
        except (ValueError, KeyError, TypeError):
            raise EngineError(f"{index_path} is not a prepared-dataset index: prepare the dataset again") from None
        if index.get("version") != LAYOUT_VERSION:
            source = index.get("source", "DATASET")
            raise EngineError(f"{self.root} was prepared with layout version {index.get('version')!r}, this engine "
                              f"reads version {LAYOUT_VERSION}: run `python -m engine prepare --source {source} "
                              f"--out {self.root}` again, which upgrades it in place")
        if split not in SPLITS + (None,):
            raise ValueError(f"unknown split {split!r}; use one of {SPLITS} or None")
        check_index(index, buildings, index_path)
        self.points = int(index.get("points", 0))
        self.size = int(index.get("size", 0))
        entries = [e for e in buildings if split is None or e.get("split") == split]
        if limit is not None:
            entries = entries[:max(0, int(limit))]
        self._entries = entries
        self.split = split

    @property
    def names(self) -> list[str]:
        return [e["name"] for e in self._entries]

    def __len__(self) -> int:
        return len(self._entries)

    def entry(self, i: int) -> dict:
        return self._entries[i]

    def path(self, i: int) -> Path:
        return self.root / "buildings" / f"{self._entries[i]['name']}.npz"

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"building {i} out of range for {len(self)} buildings")
        path = self.path(i)
        try:
            with np.load(path) as data:
                sample = {key: data[key] for key in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise EngineError(f"cannot read prepared building {path}: {error} (prepare the dataset again)") from None
        sample["name"] = self._entries[i]["name"]
        return sample

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


def entry_problem(entry) -> str | None:
    """What is wrong with one of an index's building entries (what reading it takes: a file name, a split), or
    None."""
    from ..geo.footprints import json_kind

    if not isinstance(entry, dict):
        return f"is a {json_kind(entry)}, not an object"
    name = entry.get("name")
    if not isinstance(name, str) or not name or name in (".", "..") or "/" in name or "\\" in name:
        return f"has no 'name' that is a file name (it is {name!r})"
    if entry.get("split") not in SPLITS:
        return f"({name!r}) has 'split' {entry.get('split')!r}, not one of {', '.join(SPLITS)}"
    return None


def check_index(index: dict, buildings, index_path: Path) -> None:
    """One line naming the first field or building entry of a prepared-dataset index that is missing or of the
    wrong type (a hand-edited or damaged index), before any building is read."""
    from ..geo.footprints import json_kind

    for field in ("points", "size"):
        value = index.get(field, 0)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise EngineError(f"{index_path}: its {field!r} is {value!r}, not a whole number: prepare the dataset "
                              f"again")
    if not isinstance(buildings, list):
        raise EngineError(f"{index_path}: its 'buildings' is a {json_kind(buildings)}, not a list: prepare the "
                          f"dataset again")
    for number, entry in enumerate(buildings):
        problem = entry_problem(entry)
        if problem is not None:
            raise EngineError(f"{index_path}: building entry {number} {problem}: fix that entry, or prepare the "
                              f"dataset again")


class CombinedDatasets:
    """Several prepared datasets read as one, in order (a training split and whole generated sets)."""

    def __init__(self, parts: list[PreparedDataset]):
        self.parts = [part for part in parts if len(part)]
        self.starts = np.cumsum([0] + [len(part) for part in self.parts])

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(f"building {i} out of range for {len(self)} buildings")
        part = int(np.searchsorted(self.starts, i, side="right")) - 1
        return self.parts[part][i - int(self.starts[part])]
