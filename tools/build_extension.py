"""The release build: the extension with every engine package but torch bundled, one zip per platform.

    python tools/build_extension.py dist/                 # fetch, build, validate, list
    python tools/build_extension.py dist/ --no-fetch      # the wheels already in wheels/
    python tools/build_extension.py dist/ --install-check # and install this machine's zip into a scratch Blender
    python tools/build_extension.py dist/ --wheels small/ --requirements plyfile==1.1 mapbox-earcut==1.0.3
                                                          # a bundle of those alone (tests/test_release.py)

1. ``fetch``: ``pip download --only-binary :all: --platform ... --python-version 3.11`` of ``BUNDLED`` (or the
   pins given with ``--requirements``) and
   their dependencies, with numpy held at 1.26 (Blender 4.2 and 5.0 ship it), for each of ``PLATFORMS``,
   into ``wheels/`` (ignored by git); numpy's own wheels are dropped (Blender provides it).
2. ``release_manifest``: the repository's ``blender_manifest.toml`` plus ``platforms`` and ``wheels``
   (every wheel in ``wheels/``, checked: each platform has one wheel of each distribution, for CPython 3.11).
3. The builder (``blender_ext.py build --split-platforms`` from the bpy module) on a staged copy of the
   extension (``__init__.py``, ``aim2pc_addon``, ``engine``, the wheels and that manifest), so the checkout
   is never changed: its own manifest lists no wheels, and stays buildable without them (the tests build it).
4. ``blender_ext.py validate`` on every zip; each zip must hold exactly its platform's wheels, and every
   pipeline folder under ``engine/models/`` whole (``model_index.json`` and each file and card it names, the
   files with the index's sha256: ``models_problems``); their sizes.

The pins are the newest releases with a wheel for all four platforms for Python 3.11 that allow numpy 1.26,
each within ``requirements.txt``'s range (tests/test_release.py checks both without a network).
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Every engine package but torch (installed by the preferences' button), at a version with a wheel for every
# platform below; requirements.txt's ranges allow each (tests/test_release.py).
BUNDLED = ("opencv-python-headless==4.10.0.84", "plyfile==1.1", "scipy==1.13.1", "trimesh==4.5.3", "tqdm==4.67.1",
           "rasterio==1.4.1", "shapely==2.0.6", "pyproj==3.6.1", "laspy==2.5.4", "pyogrio==0.13.0",
           "mapbox-earcut==1.0.3", "lazrs==0.6.3")
NUMPY = "numpy==1.26.4"  # what Blender 4.2 to 5.0 ship: the bundle must install beside it
# Blender's platform -> pip's --platform tags (the oldest OS each wheel may ask for: macOS 12, glibc 2.28).
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64",),
    "macos-x64": ("macosx_12_0_x86_64",),
}
STAGED = ("__init__.py", "aim2pc_addon", "engine")


def blender_ext_path() -> Path:
    """Blender's extension builder, shipped inside the bpy module."""
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        raise SystemExit("the bpy module is needed for Blender's extension builder: pip install bpy==5.0.1")
    found = sorted(Path(spec.submodule_search_locations[0]).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit("blender_ext.py not found in the bpy module")
    return found[-1]


def blender_ext():
    """blender_ext.py as a module (its wheel-to-platform rules and manifest validation)."""
    spec = importlib.util.spec_from_file_location("blender_ext", blender_ext_path())
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def normalised(name: str) -> str:
    """A distribution name as PEP 503 compares them."""
    return re.sub(r"[-_.]+", "-", name).lower()


def distribution(wheel: str) -> str:
    """A wheel file's distribution name, normalised."""
    return normalised(wheel.split("-")[0])


def fetch(folder: Path, requirements=BUNDLED) -> None:
    """Download the wheels of ``requirements`` and their dependencies for every platform into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for platform, tags in PLATFORMS.items():
        with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as constraints:
            constraints.write(NUMPY + "\n")
        command = [sys.executable, "-m", "pip", "download", "-q", "--disable-pip-version-check", "--only-binary",
                   ":all:", *[f"--platform={tag}" for tag in tags], "--python-version", "3.11", "-c",
                   constraints.name, "-d", str(folder), *requirements]
        print(f"fetching the wheels for {platform}", flush=True)
        try:
            result = subprocess.run(command, capture_output=True, text=True)
        finally:
            os.unlink(constraints.name)
        if result.returncode != 0:
            raise SystemExit(f"pip download for {platform} failed:\n{result.stderr[-3000:]}")
    for wheel in folder.glob("numpy-*.whl"):
        wheel.unlink()  # Blender's own numpy is the one the engine runs with


def platform_wheels(wheels, platform: str, ext=None) -> list[str]:
    """The wheels (file names) that Blender's builder puts in ``platform``'s zip."""
    ext = ext or blender_ext()
    return sorted(w for w in wheels if ext.blender_platform_compatible_with_wheel_platform_from_filepath(platform, w))


def check_wheels(wheels: list[str], ext=None, requirements=BUNDLED) -> list[str]:
    """What is wrong with this set of wheels as the bundle ([] when nothing): every platform needs one wheel of
    each distribution, for CPython 3.11, and every pin of ``requirements`` and its dependencies at the pinned
    versions."""
    ext = ext or blender_ext()
    problems = []
    for wheel in wheels:
        parts = wheel[:-len(".whl")].split("-")
        if len(parts) < 5 or not (set(parts[-3].split(".")) & {"cp311", "py3"} or parts[-2] == "abi3"):
            problems.append(f"{wheel}: not a wheel for CPython 3.11")
        if distribution(wheel) == "numpy":
            problems.append(f"{wheel}: Blender provides numpy")
    everywhere = {distribution(w) for w in wheels}
    pinned = {normalised(pin.split("==")[0]): pin.split("==")[1] for pin in requirements}
    for platform in PLATFORMS:
        names = [distribution(w) for w in platform_wheels(wheels, platform, ext)]
        for name in sorted(everywhere | set(pinned)):
            if names.count(name) != 1:
                problems.append(f"{platform}: {names.count(name)} wheels of {name} (one needed)")
    for wheel in wheels:
        name, version = distribution(wheel), wheel.split("-")[1]
        if name in pinned and version != pinned[name]:
            problems.append(f"{wheel}: {name} is pinned to {pinned[name]}")
    return problems


def release_manifest(manifest: str, wheels: list[str], ext=None, requirements=BUNDLED) -> str:
    """The repository's manifest (TOML text) with the release's ``platforms`` and ``wheels`` (paths under
    ``./wheels/``), placed among the top-level keys before its first table; raises ValueError naming what is
    wrong with the wheels."""
    problems = check_wheels(wheels, ext, requirements)
    if problems:
        raise ValueError("the bundled wheels are incomplete:\n" + "\n".join(problems))
    if re.search(r"^\s*(platforms|wheels)\s*=", manifest, re.M):
        raise ValueError("the source manifest already lists platforms or wheels")
    table = re.search(r"^\[", manifest, re.M)
    at = table.start() if table else len(manifest)
    listed = "".join(f'  "./wheels/{wheel}",\n' for wheel in sorted(wheels))
    added = (f"# Added by tools/build_extension.py for the release build: the bundled wheels and their platforms.\n"
             f"platforms = [{', '.join(json.dumps(p) for p in PLATFORMS)}]\nwheels = [\n{listed}]\n\n")
    return manifest[:at] + added + manifest[at:]


def stage(folder: Path, wheels_folder: Path, manifest: str) -> None:
    """The extension's source as the builder reads it, in ``folder``: the add-on, the engine, the wheels."""
    for name in STAGED:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, folder / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(source, folder / name)
    (folder / "wheels").mkdir()
    for wheel in wheels_folder.glob("*.whl"):
        os.link(wheel, folder / "wheels" / wheel.name) if wheel.stat().st_dev == folder.stat().st_dev \
            else shutil.copy2(wheel, folder / "wheels" / wheel.name)
    (folder / "blender_manifest.toml").write_text(manifest)


def models_problems(path: Path) -> list[str]:
    """What the zip at ``path`` lacks of the pipeline folders under the checkout's engine/models/ ([] when
    nothing): each folder's model_index.json, every file and card it names, each file with its sha256."""
    problems = []
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        for index in sorted((REPO / "engine" / "models").glob("*/model_index.json")):
            folder = index.parent.relative_to(REPO).as_posix()
            if f"{folder}/model_index.json" not in names:
                problems.append(f"{folder}/model_index.json is not in the zip")
            for name, entry in json.loads(index.read_text())["components"].items():
                for key in ("file", "card"):
                    if f"{folder}/{entry[key]}" not in names:
                        problems.append(f"{folder}/{entry[key]} ({name}'s {key}) is not in the zip")
                member = f"{folder}/{entry['file']}"
                if member in names and hashlib.sha256(archive.read(member)).hexdigest() != entry["sha256"]:
                    problems.append(f"{member} in the zip does not match its sha256 in {folder}/model_index.json")
    return problems


def run_blender_ext(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(blender_ext_path()), *args], capture_output=True, text=True)


def build(out: Path, wheels_folder: Path, requirements=BUNDLED) -> dict[str, Path]:
    """Build, validate and check the zips of every platform into ``out`` from the wheels of ``requirements``;
    returns platform -> zip."""
    ext = blender_ext()
    wheels = sorted(w.name for w in wheels_folder.glob("*.whl"))
    manifest = release_manifest((REPO / "blender_manifest.toml").read_text(), wheels, ext, requirements)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="aim2pc_release_", dir=out) as source:
        stage(Path(source), wheels_folder, manifest)
        result = run_blender_ext("build", "--split-platforms", "--source-dir", source, "--output-dir", str(out))
        if result.returncode != 0:
            raise SystemExit(f"the build failed:\n{result.stdout}{result.stderr}")
    version = re.search(r'^version\s*=\s*"([^"]+)"', manifest, re.M).group(1)
    zips = {}
    for platform in PLATFORMS:
        path = out / f"aim2pc-{version}-{platform.replace('-', '_')}.zip"
        result = run_blender_ext("validate", str(path))
        if result.returncode != 0:
            raise SystemExit(f"{path.name} does not validate:\n{result.stdout}{result.stderr}")
        inside = sorted(Path(n).name for n in zipfile.ZipFile(path).namelist() if n.endswith(".whl"))
        expected = platform_wheels(wheels, platform, ext)
        if inside != expected:
            raise SystemExit(f"{path.name} holds {inside}, not its platform's wheels {expected}")
        problems = models_problems(path)
        if problems:
            raise SystemExit(f"{path.name} does not hold the shipped models whole:\n" + "\n".join(problems))
        pure = sum(1 for w in inside if w.endswith("-any.whl"))
        print(f"{path.name}: {path.stat().st_size / 2**20:.1f} MiB, {len(inside)} wheels ({pure} pure Python), "
              f"validates")
        zips[platform] = path
    return zips


INSTALL = """
import sys
import bpy
result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
bpy.ops.wm.save_userpref()
print(sorted(result))
"""
# A second start of Blender, as a user's next session: its extensions' wheel folder is on sys.path ahead of
# every other site-packages. It imports the engine's packages whose distributions (argv[1], JSON) are bundled.
CHECK = """
import importlib, importlib.util, json, os, re, sys
import bpy
bpy.ops.preferences.addon_enable(module="bl_ext.user_default.aim2pc")
addon = importlib.import_module("bl_ext.user_default.aim2pc.aim2pc_addon")
local = os.path.realpath(bpy.utils.user_resource("EXTENSIONS", path=".local"))
bundled = set(json.loads(sys.argv[1]))
found = {}
for name, requirement in addon.common.deps.REQUIREMENTS.items():
    if re.sub(r"[-_.]+", "-", re.split(r"[=<>!~ ]", requirement)[0]).lower() in bundled:
        spec = importlib.util.find_spec(name)
        found[name] = None if spec is None else os.path.realpath(spec.origin)
        importlib.import_module(name)  # the bundled build imports beside Blender's numpy
print(json.dumps({"enabled": "bl_ext.user_default.aim2pc" in bpy.context.preferences.addons, "local": local,
                  "found": found, "numpy": importlib.import_module("numpy").__version__,
                  "torch": getattr(importlib.util.find_spec("torch"), "origin", None)}))
"""


def host_platform(platform: str = sys.platform, machine: str | None = None) -> str:
    """This machine's entry of ``PLATFORMS`` (Blender's platform name)."""
    import platform as platform_module

    machine = (machine or platform_module.machine()).lower()
    arch = "arm64" if machine in ("arm64", "aarch64") else "x64"
    system = {"linux": "linux", "win32": "windows", "darwin": "macos"}.get(platform, platform)
    name = f"{system}-{arch}"
    if name not in PLATFORMS:
        raise SystemExit(f"no release zip is built for {name}")
    return name


def install_check(path: Path, requirements=BUNDLED) -> dict:
    """Install ``path`` into a scratch Blender user folder (the bpy module), start Blender again, enable it
    and check that the engine packages of ``requirements`` import from the extensions' wheel folder; returns
    what the second start found."""
    bundled = sorted(normalised(pin.split("==")[0]) for pin in requirements)
    with tempfile.TemporaryDirectory(prefix="aim2pc_install_") as user:
        env = dict(os.environ, BLENDER_USER_RESOURCES=user, PYTHONPATH="")
        for script, argument in ((INSTALL, str(path)), (CHECK, json.dumps(bundled))):
            result = subprocess.run([sys.executable, "-c", script, argument], capture_output=True, text=True,
                                    env=env, cwd=user)
            if result.returncode != 0:
                raise SystemExit(f"installing {path.name} failed:\n{result.stdout[-3000:]}{result.stderr[-3000:]}")
        report = json.loads(result.stdout.strip().splitlines()[-1])
    outside = {name: origin for name, origin in report["found"].items()
               if not (origin or "").startswith(report["local"])}
    if not report["enabled"] or outside or not report["found"]:
        raise SystemExit(f"{path.name}: enabled {report['enabled']}, not from the bundled wheels: {outside}")
    print(f"{path.name}: installed, enabled at the next start; {len(report['found'])} packages import "
          f"from its bundled wheels ({report['local']}) beside Blender's numpy {report['numpy']}; torch: "
          f"{report['torch'] or 'not found (the preferences install it)'}")
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="where the zips go")
    parser.add_argument("--wheels", type=Path, default=REPO / "wheels", help="the wheel folder (default: wheels/)")
    parser.add_argument("--no-fetch", action="store_true", help="build from the wheels already there")
    parser.add_argument("--install-check", action="store_true",
                        help="install this machine's zip into a scratch Blender and enable it")
    parser.add_argument("--requirements", nargs="+", default=list(BUNDLED), metavar="PIN",
                        help="bundle these pins (name==version) instead of every engine package but torch")
    args = parser.parse_args(argv)
    if not args.no_fetch:
        fetch(args.wheels, args.requirements)
    zips = build(args.out.resolve(), args.wheels, args.requirements)
    if args.install_check:
        install_check(zips[host_platform()], args.requirements)
    return 0


if __name__ == "__main__":
    sys.exit(main())
