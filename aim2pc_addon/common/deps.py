"""The engine's Python packages: what is missing, where to look, how to install them.

torch is too large to bundle as extension wheels (a release build bundles the
others: tools/build_extension.py), so the user gets it one of two ways
(preferences): a button that runs Blender's own Python
``-m pip install --target <extension user folder>/site-packages`` with the
engine's requirements that are missing, or a field that points at an existing Python
environment's site-packages. Both folders are *appended* to ``sys.path``, so
the numpy that Blender ships stays the one the engine runs with (a numpy that
pip pulls in as a dependency is removed after the install).
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import shutil
import subprocess
import sys

import bpy

from . import bridge

# What the engine imports at run time beyond Blender's Python and its numpy:
# import name -> pip requirement, as the repository's requirements.txt writes it (tests/test_architecture.py).
REQUIREMENTS = {
    "torch": "torch==2.13.0",
    "cv2": "opencv-python-headless==4.10.0.84",
    "plyfile": "plyfile==1.1",
    "scipy": "scipy>=1.11,<1.15",  # the camera fit (Powell's method)
    "trimesh": "trimesh==4.5.3",  # the LoD2 solid's checks and its OBJ/PLY/GLB export
    "tqdm": "tqdm>=4.66",  # progress of the command line and the dataset generator
    # True size and place (engine.geo, engine.batch): GeoTIFFs, footprints, CRS, LAS.
    "rasterio": "rasterio>=1.4.1,<1.5",  # 1.4.1 and pyproj 3.6.1: the last with wheels for macOS 12 on arm64
    "shapely": "shapely==2.0.6",
    "pyproj": "pyproj>=3.6.1,<3.8",
    "laspy": "laspy==2.5.4",
    "lazrs": "lazrs==0.6.3",  # laspy's LAZ backend: a surface model given as a LAZ cloud
    "pyogrio": "pyogrio==0.13.0",  # footprints as GeoPackage, Shapefile, OpenStreetMap: GDAL's drivers
    "mapbox_earcut": "mapbox-earcut==1.0.3",  # the LoD2 solid: triangulating its faces
}
PROVIDED_BY_BLENDER = ("numpy",)
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"
TORCH_CUDA_WINDOWS_INDEX = "https://download.pytorch.org/whl/cu126"  # PyPI's Windows torch is CPU only
TORCH_INTEL_MAC = "torch==2.2.2"  # the last torch with wheels for Intel Macs
# Extra pip arguments, e.g. ["--no-index", "--find-links", "/wheels"] for an offline mirror (and the tests).
PIP_EXTRA_ARGS: list[str] = []
TORCH_BUILDS = (
    ("CPU", "CPU only (smaller download)", "torch's CPU build (on macOS PyPI's, which also runs on Apple GPUs)"),
    ("CUDA", "CUDA (NVIDIA GPUs, Linux and Windows)",
     "torch with CUDA: PyPI's on Linux, download.pytorch.org's CUDA 12.6 build on Windows; on macOS the CPU build"),
)

_added_paths: list[str] = []
_import_error: str = ""


def user_site_packages(create: bool = False) -> str | None:
    """The extension's own site-packages under Blender's extension user folder (None outside an extension)."""
    if not bridge.IS_EXTENSION:
        return None
    try:
        return bpy.utils.extension_path_user(bridge.ADDON_ID, path="site-packages", create=create)
    except Exception:  # noqa: BLE001 - an unusual install must not break the add-on
        return None


def preferences():
    addon = bpy.context.preferences.addons.get(bridge.ADDON_ID)
    return addon.preferences if addon is not None else None


def search_paths() -> list[str]:
    """The folders the add-on puts on sys.path: its own site-packages and the user's environment."""
    paths = []
    own = user_site_packages()
    if own:
        paths.append(own)
    prefs = preferences()
    if prefs is not None and prefs.python_path.strip():
        paths.append(bpy.path.abspath(prefs.python_path.strip()))
    return [os.path.normpath(path) for path in paths]


def apply_paths() -> None:
    """Append the search paths that exist to sys.path (after Blender's own, so its numpy wins)."""
    for path in list(_added_paths):
        if path not in search_paths() and path in sys.path:
            sys.path.remove(path)
            _added_paths.remove(path)
    for path in search_paths():
        if os.path.isdir(path) and path not in sys.path:
            sys.path.append(path)
            _added_paths.append(path)
    importlib.invalidate_caches()


def remove_paths() -> None:
    for path in _added_paths:
        if path in sys.path:
            sys.path.remove(path)
    _added_paths.clear()


def missing_names() -> list[str]:
    """Import names of REQUIREMENTS whose module cannot be found (cheap: nothing is imported)."""
    return [name for name in REQUIREMENTS if importlib.util.find_spec(name) is None]


def missing() -> list[str]:
    """Requirements whose module cannot be found."""
    return [REQUIREMENTS[name] for name in missing_names()]


def import_error() -> str:
    """Why the engine failed to import the last time it was tried ('' when it did or was not tried)."""
    return _import_error


def load_engine():
    """Import the engine's pipeline (and so torch); raises ImportError with one line for the panel."""
    global _import_error
    try:
        pipeline = bridge.engine("pipeline")
    except Exception as error:  # noqa: BLE001 - a broken torch raises OSError and friends, not only ImportError
        name = getattr(error, "name", None)
        _import_error = f"the engine cannot import {name}: {error}" if name else f"the engine cannot start: {error}"
        raise ImportError(_import_error) from error
    _import_error = ""
    return pipeline


def problem() -> str:
    """One line saying what is missing, or '' when the engine's packages are there."""
    absent = missing()
    if absent:
        names = ", ".join(requirement.split("==")[0] for requirement in absent)
        return (f"Missing Python packages: {names}. Install them in Edit > Preferences > Add-ons > AIM2PC, "
                f"or point it at a Python environment that has them.")
    return _import_error


def python_command() -> list[str]:
    """Blender's own Python, with the arguments Blender itself uses for subprocesses."""
    return [sys.executable, *getattr(bpy.app, "python_args", ())]


def torch_index(torch_build: str, platform: str = sys.platform) -> str | None:
    """The extra package index for torch's ``torch_build`` on ``platform`` (sys.platform), None: PyPI's.
    macOS has no CUDA, and PyPI's macOS torch is its CPU (and Metal) build."""
    if platform == "darwin":
        return None
    if torch_build == "CUDA":
        return TORCH_CUDA_WINDOWS_INDEX if platform == "win32" else None  # PyPI's Linux torch has CUDA
    return TORCH_CPU_INDEX


def platform_requirements(platform: str = sys.platform, machine: str | None = None, names=None) -> list[str]:
    """REQUIREMENTS (those of the import ``names``, default all) as pip can meet them on this platform: an
    Intel Mac gets the last torch built for it."""
    import platform as platform_module

    machine = machine or platform_module.machine()
    intel_mac = platform == "darwin" and machine == "x86_64"
    return [TORCH_INTEL_MAC if name == "torch" and intel_mac else requirement
            for name, requirement in REQUIREMENTS.items() if names is None or name in names]


def install_command(target: str, torch_build: str = "CPU", requirements=None) -> list[str]:
    requirements = platform_requirements() if requirements is None else list(requirements)
    command = [*python_command(), "-m", "pip", "install", "--disable-pip-version-check", "--no-input",
               "--upgrade", "--target", target]
    index = torch_index(torch_build)
    if index is not None:
        command += ["--extra-index-url", index]
    return command + list(PIP_EXTRA_ARGS) + requirements


def install_refusal(online_access: bool, extra_args=None) -> str:
    """Why the installer must not run ('' when it may): pip would download while Blender's Allow Online
    Access is off (an offline mirror, ``--no-index``, downloads nothing and is allowed)."""
    extra_args = PIP_EXTRA_ARGS if extra_args is None else extra_args
    if online_access or "--no-index" in extra_args:
        return ""
    return ("Blender's online access is off: turn on Edit > Preferences > System > Network > Allow Online Access "
            "to download the engine's packages, or set Existing Python Packages")


def remove_shadowing(target: str) -> list[str]:
    """Remove packages Blender provides (numpy) from the target, so Blender's copy is the one used."""
    removed = []
    if not os.path.isdir(target):
        return removed
    for entry in os.listdir(target):
        base = entry.split("-")[0].split(".")[0].lower()
        if base in PROVIDED_BY_BLENDER:
            path = os.path.join(target, entry)
            shutil.rmtree(path, ignore_errors=True) if os.path.isdir(path) else os.remove(path)
            removed.append(entry)
    return removed


def run_pip(job, command: list[str]) -> None:
    """Run pip in a subprocess for a job on the worker thread; its output lines become the job's detail."""
    from .jobs import Cancelled

    try:
        has_pip = subprocess.run([*python_command(), "-m", "pip", "--version"], capture_output=True).returncode == 0
        if not has_pip:
            job.detail("Setting up pip (ensurepip)")
            subprocess.run([*python_command(), "-m", "ensurepip", "--upgrade"], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as error:
        raise RuntimeError(f"Blender's Python has no pip and ensurepip failed ({error})") from None
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    tail: list[str] = []
    try:
        for line in process.stdout:
            line = line.rstrip()
            if line:
                tail = (tail + [line])[-20:]
                print("AIM2PC pip:", line)
                job.detail(line[:120])
            if job.cancel_event.is_set():
                process.terminate()
                process.wait(30)
                raise Cancelled()
        code = process.wait()
    finally:
        if process.poll() is None:
            process.kill()
    if code != 0:
        last = next((line for line in reversed(tail) if "error" in line.lower()), tail[-1] if tail else "")
        raise RuntimeError(f"pip failed (exit {code}): {last}")
