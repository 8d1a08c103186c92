"""The repository as others get it: no tracked link leads out of it, and ``pip install .`` gives the engine (its
models included, at any depth) and the ``aim2pc`` command, which works from any folder."""
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from helpers import EXAMPLE_IMAGE, REPO

SYMLINK_MODE = "120000"


def git(*arguments: str) -> str:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("the repository is not a git checkout here")
    return subprocess.run(["git", *arguments], cwd=REPO, check=True, capture_output=True, text=True).stdout


def test_no_tracked_link_points_outside_the_repository():
    """A link to one machine's folder (the ``data`` link was one) breaks every other clone."""
    leaving = []
    for line in git("ls-files", "-s", "-z").split("\0"):
        if not line.startswith(SYMLINK_MODE + " "):
            continue
        facts, path = line.split("\t", 1)
        target = git("cat-file", "-p", facts.split()[1])  # a link's blob is its target
        resolved = (REPO / path).parent.joinpath(target).resolve()
        if not resolved.is_relative_to(REPO):
            leaving.append(f"{path} -> {target}")
    assert not leaving, f"tracked links leaving the repository: {leaving}"


def working_tree_copy(folder: Path) -> Path:
    """The files pip would see in the working tree (tracked or new, not ignored), copied to ``folder``: the
    build's own build/ and egg-info then stay out of the repository, and stale ones there cannot leak in."""
    listed = git("ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    for name in filter(None, listed):
        source = REPO / name
        if source.is_file() and not source.is_symlink():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, folder / name)
    return folder


def fresh_venv(folder: Path) -> Path:
    """A new venv that sees this interpreter's packages (torch, setuptools, pip: no network needed) through a
    .pth file, behind its own site-packages, where the engine is installed; its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    python = folder / ("Scripts" if os.name == "nt" else "bin") / "python"
    own = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], check=True,
                         capture_output=True, text=True).stdout.strip()
    (Path(own) / "outer_packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


@pytest.mark.slow
def test_pip_install_gives_the_aim2pc_command_with_the_models(tmp_path):
    source = working_tree_copy(tmp_path / "source")
    nested_card = Path("engine/models/nested/deeper/card.md")  # the pattern must reach any depth
    (source / nested_card).parent.mkdir(parents=True)
    (source / nested_card).write_text("a model card\n")
    python = fresh_venv(tmp_path / "venv")
    pip = [python, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(tmp_path / "dist"),
                    str(source)], check=True, capture_output=True, text=True)
    (wheel,) = (tmp_path / "dist").glob("aim2pc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    models = {path.relative_to(source).as_posix() for path in (source / "engine" / "models").rglob("*")
              if path.is_file() and not path.name.startswith(".")}  # .gitattributes and such: git's, not models
    assert nested_card.as_posix() in models and len(models) >= 3
    assert models <= names, f"models missing from the wheel: {sorted(models - names)}"
    packaged = {name.split("/")[0] for name in names}
    assert packaged == {"engine", wheel.name.split("-py3")[0] + ".dist-info"}, packaged  # no root, add-on, tests

    subprocess.run([*pip, "install", "--no-deps", "--no-index", str(wheel)], check=True, capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    command = python.parent / "aim2pc"
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}

    def aim2pc(*arguments):
        return subprocess.run([str(command), *arguments], cwd=elsewhere, env=environment, capture_output=True,
                              text=True, timeout=300)

    usage = aim2pc("--help")
    assert usage.returncode == 0, usage.stderr
    assert usage.stdout.startswith("usage: aim2pc ")
    for subcommand in ("reconstruct", "segment", "batch", "prepare", "train", "train-roof", "evaluate"):
        assert subcommand in usage.stdout
    for subcommand in ("reconstruct", "segment"):
        usage = aim2pc(subcommand, "--help")
        assert usage.returncode == 0, usage.stderr
        assert usage.stdout.startswith(f"usage: aim2pc {subcommand} ") and "--out" in usage.stdout
    refused = aim2pc("reconstruct")
    assert refused.returncode == 2 and "see aim2pc reconstruct --help" in refused.stderr

    # The installed engine, not the repository's, reads the photo with its installed roof network.
    mask = elsewhere / "masks" / "house.png"
    segmented = aim2pc("segment", str(EXAMPLE_IMAGE), "--out", str(mask))
    assert segmented.returncode == 0, segmented.stderr
    assert mask.stat().st_size > 0
    where = subprocess.run([python, "-c", "import engine; print(engine.__file__)"], cwd=elsewhere, env=environment,
                           check=True, capture_output=True, text=True).stdout.strip()
    assert Path(where).is_relative_to(tmp_path / "venv"), where
