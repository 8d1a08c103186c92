"""The engine's Python packages: what is missing, where to look, how to install them.

torch is too large to bundle as extension wheels (a release build bundles the
others: tools/build_extension.py), so the user gets it one of two ways
(preferences): a button that runs Blender's own Python
``-m pip install --target <extension user folder>/site-packages`` with the
engine's requirements that are missing, or a field that points at an existing Python
environment's site-packages. Both folders are *appended* to ``sys.path``, so
the numpy that Blender ships stays the one the engine runs with (a numpy that
pip pulls in as a dependency is removed after the install).

The install states its expected download before it starts (``download_estimate``), shows pip's progress
(``PipProgress`` reads pip's output lines) and keeps pip's output in a log file beside the site-packages. pip
installs into a staging folder beside the site-packages, moved into place only once pip has succeeded, so a
cancelled or failed install leaves nothing half-installed.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from urllib.parse import unquote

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

# What pip downloads, MB, for each import name: its Linux x86_64 CPython 3.11 wheel and the dependencies only it
# pulls in (torch's sympy, networkx, jinja2...; rasterio's click, attrs...). Measured from the wheels that
# ``pip install --dry-run --ignore-installed --report`` chose (sizes of PyPI's files and of torch 2.13.0's CPU
# wheel, 191.8 MB); other platforms' wheels differ by a few tens of percent.
DOWNLOAD_MB = {"torch": 202.2, "cv2": 49.9, "scipy": 41.2, "rasterio": 36.3, "pyogrio": 33.4, "pyproj": 9.5,
               "shapely": 2.5, "trimesh": 0.7, "lazrs": 0.6, "plyfile": 0.1, "tqdm": 0.1, "laspy": 0.1,
               "mapbox_earcut": 0.1}
TORCH_CUDA_MB = 2741.4  # PyPI's Linux torch 2.13.0 with its NVIDIA libraries and triton, measured the same way
NUMPY_MB = 16.8  # every package but torch and tqdm pulls numpy in (deleted after: Blender's is used)
# Download and install together: the installer took 4.5 minutes for 1.4 GB in issue #40's walk.
INSTALL_MB_PER_S = 1400 / (4.5 * 60)
LOG_NAME = "pip-install.log"
STAGING_SUFFIX = ".installing"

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


def download_estimate(names, torch_build: str = "CPU") -> dict[str, float]:
    """MB that pip is expected to download for the import ``names``: each name's share, numpy's when pulled in."""
    parts = {name: (TORCH_CUDA_MB if name == "torch" and torch_build == "CUDA" and sys.platform != "darwin"
                    else DOWNLOAD_MB.get(name, 0.0)) for name in names}
    if set(names) - {"torch", "tqdm"}:
        parts["numpy"] = NUMPY_MB
    return parts


def estimate_text(names, torch_build: str = "CPU") -> str:
    """One line stating the download's size and time before it starts."""
    parts = download_estimate(names, torch_build)
    total = sum(parts.values())
    largest = ", ".join(f"{name} {mb:.0f} MB" for name, mb in sorted(parts.items(), key=lambda p: -p[1])[:3]
                        if mb >= 1)
    seconds = total / INSTALL_MB_PER_S
    clock = f"{seconds / 60:.0f} min" if seconds >= 90 else f"{max(seconds, 1):.0f} s"
    return (f"Downloads about {total:.0f} MB{f' ({largest})' if largest else ''}: about {clock} "
            f"at {INSTALL_MB_PER_S:.1f} MB/s")


def log_path() -> str | None:
    """The installer's log, pip's output whole, in the extension's user folder (None outside an extension)."""
    target = user_site_packages()
    return os.path.join(os.path.dirname(target), LOG_NAME) if target else None


SIZE_UNITS = {"bytes": 1, "kB": 1e3, "MB": 1e6, "GB": 1e9}


class PipProgress:
    """What pip's output lines say: the fraction done and what it is doing now.

    Downloads fill the first ``DOWNLOAD_SHARE`` of the bar, by their bytes against the expected total (raised
    when pip downloads more); unpacking them fills the rest. pip names each file as it starts it
    ("Downloading NAME (41.2 MB)", "Using cached ...", "Processing PATH" for a local wheel), and is done with it
    at its next line; from pip 24.1, with ``--progress-bar raw``, it tells the bytes as they come ("Progress DONE
    of TOTAL")."""

    DOWNLOAD_SHARE = 0.9

    def __init__(self, expected_bytes: float):
        self.expected = max(float(expected_bytes), 1.0)
        self.finished = 0.0  # bytes of the files pip is done with
        self.current = 0.0  # bytes of the file it is on
        self.current_done = 0.0
        self.fraction = 0.0
        self.text = "Starting pip"

    def _next_file(self, size: float) -> None:
        self.finished += self.current
        self.current, self.current_done = size, 0.0

    def _downloaded(self) -> None:
        done = self.finished + self.current_done
        self.expected = max(self.expected, self.finished + self.current)
        self.fraction = max(self.fraction, self.DOWNLOAD_SHARE * min(done / self.expected, 1.0))

    def feed(self, line: str) -> bool:
        """Read one line; True when the fraction or the text changed."""
        before = (self.fraction, self.text)
        line = line.strip()
        if not line.startswith("Progress "):
            # pip says nothing while it downloads: its next line means the file it was on is done.
            self.current_done = self.current
            self._downloaded()
        sized = re.match(r"(Downloading|Using cached) (\S+) \(([\d.]+) (bytes|kB|MB|GB)\)", line)
        if line.startswith("Collecting "):
            self.text = f"Resolving {line.split()[1]}"
        elif sized:
            verb, name, amount, unit = sized.groups()
            self._next_file(float(amount) * SIZE_UNITS[unit])
            if verb == "Using cached":
                self.current_done = self.current
            self.text = f"{verb} {wheel_name(name)} ({amount} {unit})"
            self._downloaded()
        elif line.startswith("Processing ") and os.path.isfile(line[len("Processing "):]):
            path = line[len("Processing "):]
            self._next_file(os.path.getsize(path))
            self.current_done = self.current
            self.text = f"Reading {wheel_name(path)}"
            self._downloaded()
        elif re.match(r"Progress \d+ of \d+$", line):
            done, total = map(int, line.split()[1::2])
            self.current, self.current_done = float(total), float(done)
            self._downloaded()
        elif line.startswith("Installing collected packages:"):
            self._next_file(0.0)
            self.fraction = self.DOWNLOAD_SHARE
            self.text = "Installing " + line.split(":", 1)[1].strip()
        elif line.startswith("Successfully installed"):
            self.fraction, self.text = 1.0, "Installed"
        return (self.fraction, self.text) != before


def wheel_name(location: str) -> str:
    """The distribution a wheel's path or URL names (``torch`` for ``.../torch-2.13.0%2Bcpu-...whl``)."""
    return unquote(location.replace("\\", "/").rsplit("/", 1)[-1]).split("-")[0]


def pip_version(command: list[str]) -> tuple[int, ...] | None:
    """The version of pip that ``command`` (a Python) runs, None where it has none."""
    try:
        result = subprocess.run([*command, "-m", "pip", "--version"], capture_output=True, text=True)
    except OSError:
        return None
    found = re.match(r"pip (\d+)\.(\d+)", result.stdout) if result.returncode == 0 else None
    return tuple(map(int, found.groups())) if found else None


def install(job, target: str, command_for, expected_mb: float, log: str) -> list[str]:
    """Install with pip for a job on the worker thread: ``command_for(folder)`` is pip's command line for a
    folder, run for a staging folder beside ``target`` whose packages replace those of ``target`` once pip has
    succeeded; pip's output goes to ``log``. Returns what was removed as shadowing Blender's packages."""
    from .jobs import Cancelled

    version = pip_version(python_command())
    if version is None:
        job.detail("Setting up pip (ensurepip)")
        try:
            subprocess.run([*python_command(), "-m", "ensurepip", "--upgrade"], check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as error:
            raise RuntimeError(f"Blender's Python has no pip and ensurepip failed ({error})") from None
        version = pip_version(python_command()) or (0,)
    staging = target + STAGING_SUFFIX
    shutil.rmtree(staging, ignore_errors=True)  # what a killed Blender left
    command = command_for(staging)
    if version >= (24, 1):
        command[command.index("install") + 1:command.index("install") + 1] = ["--progress-bar", "raw"]
    try:
        run_pip(job, command, PipProgress(expected_mb * 1e6), log)
        if job.cancel_event.is_set():
            raise Cancelled()
        removed = remove_shadowing(staging)
        os.makedirs(target, exist_ok=True)
        for entry in os.listdir(staging):
            placed = os.path.join(target, entry)
            if os.path.isdir(placed) and not os.path.islink(placed):
                shutil.rmtree(placed)
            elif os.path.lexists(placed):
                os.remove(placed)
            os.replace(os.path.join(staging, entry), placed)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return removed + remove_shadowing(target)


def run_pip(job, command: list[str], progress: PipProgress, log: str) -> None:
    """Run pip in a subprocess for a job: its output lines go to ``log`` and move ``progress``, which the job
    reports; cancelling the job terminates pip at once (a reader thread waits on pip's output)."""
    from .jobs import Cancelled

    lines: queue.Queue = queue.Queue()
    tail: list[str] = []
    with open(log, "w", encoding="utf-8") as out:
        out.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {subprocess.list2cmdline(command)}\n")
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   bufsize=1, errors="replace")

        def read() -> None:
            for line in process.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=read, name="AIM2PC pip output", daemon=True).start()
        try:
            while True:
                if job.cancel_event.is_set():
                    process.terminate()
                    process.wait(30)
                    out.write("cancelled: pip terminated\n")
                    raise Cancelled()
                try:
                    line = lines.get(timeout=0.2)
                except queue.Empty:
                    continue
                if line is None:
                    break
                out.write(line)
                out.flush()
                line = line.rstrip()
                if line:
                    tail = (tail + [line])[-20:]
                if progress.feed(line):
                    job.detail(progress.text[:120])
                    job.progress(round(progress.fraction * 100), 100)
            code = process.wait()
            out.write(f"exit {code}\n")
        finally:
            if process.poll() is None:
                process.kill()
    if code != 0:
        last = next((line for line in reversed(tail) if "error" in line.lower()), tail[-1] if tail else "")
        raise RuntimeError(f"pip failed (exit {code}): {last} (pip's output: {log})")
