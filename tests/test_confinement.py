"""A batch touches only what it made, inside its output folder (issue 39): links where it writes are refused,
records naming paths elsewhere are never followed, and files it did not write are never removed. Decoys are
checked byte for byte."""
import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.errors import EngineError

sys.path.insert(0, str(REPO / "examples"))
from make_block import make_block  # noqa: E402

SETTINGS = Settings(points=300, batch_size=2)


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return make_block(tmp_path_factory.mktemp("block"), count=2, world_file=True)


@pytest.fixture(scope="module")
def finished(block, tmp_path_factory):
    """A finished run, copied by the tests that tamper with it."""
    out = tmp_path_factory.mktemp("finished") / "out"
    run_batch(block["tif"], block["geojson"], out, settings=SETTINGS, workers=1)
    return out


def run(block, out, footprints=None, **options):
    return run_batch(block["tif"], footprints or block["geojson"], out, settings=SETTINGS, workers=1, **options)


def decoy(folder):
    """A folder outside OUT with a file whose bytes the tests check."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "victim.txt").write_bytes(b"the user's own file\n")
    return folder / "victim.txt"


def copy_of(finished, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    return out


@pytest.mark.parametrize("name", [".staging", "buildings", ".staging/buildings"])
def test_a_link_in_place_of_a_folder_the_run_writes_in_is_refused_and_its_target_untouched(block, tmp_path, name):
    victim = decoy(tmp_path / "elsewhere")
    out = tmp_path / "out"
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    (out / name).symlink_to(victim.parent, target_is_directory=True)
    with pytest.raises(EngineError, match="symbolic link") as refused:
        run(block, out)
    assert "\n" not in str(refused.value) and name.split("/")[-1] in str(refused.value)
    assert sorted(victim.parent.iterdir()) == [victim] and victim.read_bytes() == b"the user's own file\n"


def test_a_link_in_place_of_a_building_file_is_refused_before_any_work(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    victim = decoy(tmp_path / "elsewhere")
    ply = out / "buildings/H0000.ply"
    ply.unlink()
    ply.symlink_to(victim)
    before = (out / "manifest.json").read_bytes()
    with pytest.raises(EngineError, match="symbolic link"):
        run(block, out)
    assert victim.read_bytes() == b"the user's own file\n" and (out / "manifest.json").read_bytes() == before
    assert not (out / ".staging").exists()


def test_records_naming_files_outside_out_are_redone_never_followed(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    victim = decoy(tmp_path / "elsewhere")
    facts = {"bytes": victim.stat().st_size, "sha256": hashlib.sha256(victim.read_bytes()).hexdigest()}
    outside = "../../elsewhere/victim.txt"
    # A committed record and a staged one (what a stopped run leaves) whose files name the decoy.
    committed = json.loads((out / "buildings/H0000.json").read_text())
    committed.update(files={outside: facts}, ply=outside)
    (out / "buildings/H0000.json").write_text(json.dumps(committed))
    staged = json.loads((out / "buildings/H0001.json").read_text())
    staged.update(files={**staged["files"], outside: facts})
    (out / ".staging/buildings").mkdir(parents=True)
    (out / ".staging/buildings/H0001.json").write_text(json.dumps(staged))
    manifest = run(block, out)
    assert (manifest["done"], manifest["resumed"]) == (2, 1)  # H0000 redone; H0001 resumed from OUT's record
    for entry in manifest["buildings"]:
        assert entry["ply"] == f"buildings/{entry['id']}.ply" and all(name.startswith("buildings/")
                                                                      for name in entry["files"])
    assert sorted(victim.parent.iterdir()) == [victim] and victim.read_bytes() == b"the user's own file\n"


def test_a_staged_building_file_linked_elsewhere_is_refused_before_any_work(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    # The same bytes, through a link: the record's facts match, but the file is not one inside OUT.
    (out / ".staging/buildings").mkdir(parents=True)
    for name in ("H0000.json", "H0000.ply"):
        shutil.copy(out / "buildings" / name, outside / name)
    (out / ".staging/buildings/H0000.ply").symlink_to(outside / "H0000.ply")
    shutil.copy(outside / "H0000.json", out / ".staging/buildings/H0000.json")
    with pytest.raises(EngineError, match="symbolic link"):
        run(block, out)
    assert (outside / "H0000.ply").read_bytes() == (out / "buildings/H0000.ply").read_bytes()


MINE = {"survey.xlsx": b"PK\x03\x04 a spreadsheet", "H0000.notes.txt": b"my notes on H0000",
        "H0000.JSON.bak": b"a backup", "old.json": json.dumps({"id": "other"}).encode()}


@pytest.mark.parametrize("folder", ["", "buildings"])
def test_a_first_run_into_a_folder_of_other_files_is_refused_with_one_line(block, tmp_path, capsys, folder):
    from engine.cli import main

    out = tmp_path / "fresh"
    (out / folder).mkdir(parents=True, exist_ok=True)
    for name, data in MINE.items():
        (out / folder / name).write_bytes(data)
    before = snapshot(tmp_path)
    code = main(["batch", "--image", str(block["tif"]), "--footprints", str(block["geojson"]), "--out", str(out),
                 "--quiet"])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "give an empty folder, or a new sub-folder" in lines[0], lines
    assert snapshot(tmp_path) == before and sorted(path.name for path in out.iterdir()) == sorted(
        [folder] if folder else MINE)
    # A folder holding only what a file browser leaves is empty to a run.
    (tmp_path / "browsed").mkdir()
    (tmp_path / "browsed/.DS_Store").write_bytes(b"Bud1")
    assert run(block, tmp_path / "browsed")["done"] == 2
    assert (tmp_path / "browsed/.DS_Store").read_bytes() == b"Bud1"


def test_files_in_buildings_the_project_did_not_write_are_never_removed(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    for name, data in MINE.items():
        (out / "buildings" / name).write_bytes(data)
    (out / "buildings/H0000.json").unlink()  # H0000 is redone, its files replaced
    manifest = run(block, out)
    assert manifest["done"] == 2 and manifest["resumed"] == 1
    for name, data in MINE.items():
        assert (out / "buildings" / name).read_bytes() == data, name
    # A second run over it (resumed) leaves them too.
    run(block, out)
    for name, data in MINE.items():
        assert (out / "buildings" / name).read_bytes() == data, name


def snapshot(folder):
    return {path: path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


@pytest.mark.parametrize("place", ["the image's folder", "the footprints' folder", "the image itself",
                                   "a folder above the footprints"])
def test_an_out_that_is_or_holds_an_input_is_refused_with_one_line_and_nothing_written(block, tmp_path, capsys,
                                                                                       place):
    from engine.cli import main

    inputs = tmp_path / "inputs"
    (inputs / "buildings").mkdir(parents=True)
    image = shutil.copy(block["png"], inputs / "orthophoto.png")
    for suffix in (".pgw", ".prj"):
        shutil.copy(Path(block["png"]).with_suffix(suffix), inputs / f"orthophoto{suffix}")
    footprints = shutil.copy(block["geojson"], inputs / "buildings/footprints.geojson")
    out = {"the image's folder": inputs, "the footprints' folder": inputs / "buildings",
           "the image itself": image, "a folder above the footprints": tmp_path}[place]
    before = snapshot(tmp_path)
    code = main(["batch", "--image", str(image), "--footprints", str(footprints), "--out", str(out), "--quiet"])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "never writes over its inputs" in lines[0], lines
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("flag, given, name", [("--out", None, "house.png"), ("--cityjson-out", None, "house.png"),
                                              ("--mesh-out", "--mask", "mask.glb")])
def test_reconstruct_refuses_an_output_that_is_its_input(tmp_path, capsys, flag, given, name):
    from engine.cli import main

    photo = tmp_path / "house.png"
    photo.write_bytes(b"\x89PNG not really, but never read")
    arguments = ["reconstruct", str(photo)] + (["--out", str(tmp_path / "house.ply")] if flag != "--out" else [])
    if given:
        (tmp_path / name).write_bytes(b"the mask, never read")
        arguments += [given, str(tmp_path / name)]
    arguments += [flag, str(tmp_path / name)]
    before = snapshot(tmp_path)
    code = main(arguments)
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "never writes over its inputs" in lines[0] and flag in lines[0], lines
    assert snapshot(tmp_path) == before


def one_footprint(block, path):
    document = json.loads(Path(block["geojson"]).read_text())
    document["features"] = document["features"][:1]
    path.write_text(json.dumps(document))
    return path


def test_a_subset_leaves_the_other_buildings_alone_and_prune_removes_them_saying_how_many(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    other = {path.name: path.read_bytes() for path in (out / "buildings").glob("H0001.*")}
    assert {"H0001.json", "H0001.ply"} <= set(other)
    manifest = run(block, out, limit=1)
    assert [entry["id"] for entry in manifest["buildings"]] == ["H0000"] and manifest["pruned"] == 0
    assert {path.name: path.read_bytes() for path in (out / "buildings").glob("H0001.*")} == other
    shorter = one_footprint(block, tmp_path / "shorter.geojson")
    manifest = run(block, out, footprints=shorter)
    assert [entry["id"] for entry in manifest["buildings"]] == ["H0000"]
    assert {path.name: path.read_bytes() for path in (out / "buildings").glob("H0001.*")} == other
    # --limit with --prune: H0001 is still in the file, so it stays.
    run(block, out, limit=1, prune=True)
    assert {path.name: path.read_bytes() for path in (out / "buildings").glob("H0001.*")} == other
    (out / "buildings/survey.xlsx").write_bytes(b"mine")
    manifest = run(block, out, footprints=shorter, prune=True)
    assert manifest["pruned"] == 1 and not list((out / "buildings").glob("H0001.*"))
    assert (out / "buildings/survey.xlsx").read_bytes() == b"mine"
    assert json.loads((out / "manifest.json").read_text())["pruned"] == 1


def test_the_batch_command_says_how_many_it_pruned(block, finished, tmp_path, capsys):
    from engine.cli import main

    out = copy_of(finished, tmp_path)
    shorter = one_footprint(block, tmp_path / "shorter.geojson")
    code = main(["batch", "--image", str(block["tif"]), "--footprints", str(shorter), "--out", str(out), "--points",
                 str(SETTINGS.points), "--batch-size", str(SETTINGS.batch_size), "--workers", "1", "--prune"])
    assert code == 0
    assert "removed 1 buildings no longer in the footprints (--prune)" in capsys.readouterr().out


def test_a_second_run_into_the_same_folder_is_refused_naming_the_first(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    refusals = []

    def second_run(done, total):  # called by the first run while it holds OUT
        if not refusals:
            before = snapshot(out)
            with pytest.raises(EngineError) as refused:
                run(block, out)
            refusals.append(str(refused.value))
            assert snapshot(out) == before

    manifest = run_batch(block["tif"], block["geojson"], out, settings=SETTINGS, workers=1, progress=second_run)
    assert manifest["done"] == 2 and len(refusals) == 1 and "\n" not in refusals[0]
    assert f"another run is writing {out} (pid {os.getpid()} on {socket.gethostname()}" in refusals[0]
    assert not (out / ".run.lock").exists()


def test_a_lock_of_a_live_process_or_another_host_is_refused_and_kept(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        for lock in ({"pid": sleeper.pid, "host": socket.gethostname(), "started": "2026-01-01T00:00:00+0000"},
                     {"pid": 1, "host": "another-machine", "started": "2026-01-01T00:00:00+0000"}):
            (out / ".run.lock").write_text(json.dumps(lock))
            before = snapshot(out)
            with pytest.raises(EngineError, match=f"pid {lock['pid']} on {lock['host']}"):
                run(block, out)
            assert snapshot(out) == before
    finally:
        sleeper.kill()
        sleeper.wait()


def test_a_killed_runs_lock_is_taken_over_with_a_note(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    gone = subprocess.Popen(["true"])
    gone.wait()
    (out / ".run.lock").write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(),
                                               "started": "2026-01-01T00:00:00+0000"}))
    manifest = run(block, out)
    assert manifest["done"] == 2 and not (out / ".run.lock").exists()
    assert any(f"took over the lock of a run that stopped without finishing (pid {gone.pid}" in warning
               for warning in manifest["warnings"])


def renamed(block, path, names):
    document = json.loads(Path(block["geojson"]).read_text())
    for feature, name in zip(document["features"], names):
        feature["id"] = name
    path.write_text(json.dumps(document))
    return path


def test_ids_become_file_names_that_cannot_collide(tmp_path):
    from engine.geo.footprints import MAX_ID_LENGTH, read_footprints

    long = "x" * 240
    names = ["H", "h", "H.city", "H_city", long, long[:-1] + "y", "con", "a/b\\c"]
    document = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "id": name, "properties": {},
         "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]]}}
        for name in names]}
    (tmp_path / "ids.geojson").write_text(json.dumps(document))
    ids = [footprint.id for footprint in read_footprints(tmp_path / "ids.geojson", "EPSG:4326")]
    assert len({building_id.lower() for building_id in ids}) == len(names)
    assert all("." not in building_id and "/" not in building_id and "\\" not in building_id for building_id in ids)
    assert ids[:2] == ["H", "h_2"] and ids[2] != ids[3]
    assert all(len(building_id) <= MAX_ID_LENGTH for building_id in ids) and ids[4] != ids[5]
    assert ids[6].upper() != "CON"


def test_ids_that_would_share_files_each_get_their_own(block, tmp_path):
    footprints = renamed(block, tmp_path / "clash.geojson", ["H", "H.city"])
    out = tmp_path / "out"
    manifest = run_batch(block["tif"], footprints, out, settings=Settings(points=300, batch_size=2, cityjson=True),
                         workers=1)
    assert manifest["done"] == 2
    first, second = manifest["buildings"]
    assert not set(first["files"]) & set(second["files"])
    for entry in manifest["buildings"]:
        for name, facts in entry["files"].items():
            assert hashlib.sha256((out / name).read_bytes()).hexdigest() == facts["sha256"], name


def test_a_building_whose_file_cannot_be_written_fails_alone(block, tmp_path):
    out = tmp_path / "out"
    # A folder where H0000's cloud goes: os.replace cannot put a file there.
    (out / ".staging/buildings/H0000.ply").mkdir(parents=True)
    (out / ".staging/buildings/H0000.ply/inside.txt").write_bytes(b"kept")
    manifest = run(block, out)
    entries = {entry["id"]: entry for entry in manifest["buildings"]}
    assert entries["H0000"]["status"] == "failed" and "could not be written" in entries["H0000"]["reason"]
    assert entries["H0001"]["status"] == "done" and (out / "buildings/H0001.ply").is_file()
    assert not (out / "buildings/H0000.ply").exists()


@pytest.mark.parametrize("name", ["block.ply", "manifest.json", "orthophoto.png", "block.city.json"])
def test_a_link_in_place_of_a_block_file_is_refused_before_any_write(block, finished, tmp_path, name):
    """Refused up front, not at the commit: by then the run would have rewritten the staged record a stopped run
    left (here a damaged one, which a run redoes) and removed its leftovers."""
    out = copy_of(finished, tmp_path)
    victim = decoy(tmp_path / "elsewhere")
    (out / name).unlink(missing_ok=True)
    (out / name).symlink_to(victim)
    staged = json.loads((out / "buildings/H0000.json").read_text())
    (out / ".staging/buildings").mkdir(parents=True)
    (out / ".staging/buildings/H0000.json").write_text(json.dumps({**staged, "files": {
        path: "x" for path in staged["files"]}}))
    (out / ".staging/block.las").write_bytes(b"a stopped run's staged block file")
    before = snapshot(out)
    with pytest.raises(EngineError, match="symbolic link") as refused:
        run(block, out)
    assert "\n" not in str(refused.value) and name in str(refused.value)
    assert snapshot(out) == before and os.readlink(out / name) == str(victim)
    assert sorted(victim.parent.iterdir()) == [victim] and victim.read_bytes() == b"the user's own file\n"


DAMAGED = {"deep object": '{"a":' * 200_000 + "1" + "}" * 200_000, "deep list": "[" * 200_000 + "]" * 200_000,
           "a list": "[]", "a number": "5", "done NaN": '{"done": NaN}', "done infinite": '{"done": Infinity}',
           "done text": '{"done": "2"}', "done true": '{"done": true}', "not UTF-8": '\udcff{"done": 2}'}


@pytest.mark.parametrize("kind", sorted(DAMAGED))
def test_a_damaged_manifest_in_out_is_replaced_never_a_traceback(block, finished, tmp_path, kind):
    """json.loads of a manifest nested past the parser's depth raises RecursionError (not a ValueError), and
    int(inf) OverflowError: the commit's count of the earlier run's buildings reads such a manifest as none."""
    from engine.batch.store import earlier_done

    out = copy_of(finished, tmp_path)
    assert earlier_done(out) == 2
    (out / "manifest.json").write_bytes(DAMAGED[kind].encode("utf-8", "surrogateescape"))
    assert earlier_done(out) == 0
    manifest = run(block, out)  # the buildings' records are intact: resumed, and the manifest written anew
    assert (manifest["done"], manifest["resumed"]) == (2, 2)
    assert json.loads((out / "manifest.json").read_text())["done"] == 2


def test_a_lock_holds_its_run_from_its_first_instant(block, finished, tmp_path, monkeypatch):
    """Made exclusively and empty, then written, a lock read by a run starting at the same moment was refused
    as "not a lock this project wrote": it is written beside, then linked in place whole."""
    out = copy_of(finished, tmp_path)
    seen, link = [], os.link

    def linked(source, target):
        link(source, target)
        seen.append(Path(target).read_text())

    monkeypatch.setattr(os, "link", linked)
    run(block, out)
    assert json.loads(seen[0])["pid"] == os.getpid() and not (out / ".run.lock").exists()
    assert not list(out.glob(".run.lock*"))


def test_two_runs_taking_over_a_killed_runs_lock_at_once_leave_it_to_one(tmp_path):
    from engine.batch.store import make_lock, take_over

    path = tmp_path / ".run.lock"
    stale = json.dumps({"pid": 999999, "host": socket.gethostname(), "started": "2026-01-01T00:00:00+0000"})
    first, second = (json.dumps({"pid": pid, "host": "h", "started": "s"}) for pid in (1, 2))
    path.write_text(stale)
    assert take_over(path, stale) and not path.exists()  # both read the stale lock; the first takes it over
    assert make_lock(path, first)
    assert not take_over(path, stale)  # the second finds the first's lock in its place and leaves it
    assert not make_lock(path, second)
    assert path.read_text() == first and sorted(tmp_path.iterdir()) == [path]
