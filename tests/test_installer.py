"""Install Engine Packages shows its work (issue 40, item 7), in the installed extension with real bpy and real
pip from a local wheel folder (``--no-index --find-links``): the download's size and time stated before it
starts, its progress in the preferences' terms and in Blender's status bar, pip's output in a log file and not
on the console, and a cancel that terminates pip mid-install and leaves nothing installed.

The pytest process builds the zip; a subprocess (BLENDER_USER_RESOURCES must be set before bpy is imported)
installs it, runs the installer on its thread (``jobs.FORCE_ASYNC``, polled as the timer would) and writes
what it saw as JSON. The subprocess is this file run as a script (``driver``).
"""
from __future__ import annotations

import argparse
import base64
import hashlib
import importlib
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODULE = "bl_ext.user_default.aim2pc"
# A wheel of this many files takes pip a few seconds to unpack here: long enough to cancel it mid-install.
BULK_FILES = 6000


def write_wheel(folder: Path, name: str, files: dict[str, bytes]) -> Path:
    """A real wheel (METADATA, WHEEL, RECORD with hashes) holding ``files`` under the package ``name``."""
    info = f"{name}-1.0.dist-info"
    members = {f"{name}/{path}": data for path, data in files.items()}
    members[f"{info}/METADATA"] = f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n".encode()
    members[f"{info}/WHEEL"] = b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
    record = [f"{path},sha256={base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b'=').decode()},"
              f"{len(data)}" for path, data in members.items()]
    members[f"{info}/RECORD"] = ("\n".join(record + [f"{info}/RECORD,,"]) + "\n").encode()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as wheel:
        for member, data in members.items():
            wheel.writestr(member, data)
    return path


def write_wheels(folder: Path) -> dict[str, str]:
    """Four packages: a small one, two of 2 MB of data each, one of BULK_FILES files (the one to cancel)."""
    wheels = {
        "aim2pc_probe": write_wheel(folder, "aim2pc_probe", {"__init__.py": b"VALUE = 42\n"}),
        **{name: write_wheel(folder, name, {"__init__.py": b"", "data.bin": os.urandom(2_000_000)})
           for name in ("aim2pc_data_a", "aim2pc_data_b")},
        "aim2pc_bulk": write_wheel(folder, "aim2pc_bulk", {"__init__.py": b"", **{
            f"part_{index:05d}.py": f"VALUE = {index}\n".encode() for index in range(BULK_FILES)}}),
    }
    return {name: str(path) for name, path in wheels.items()}


def install(addon, requirements: dict[str, str], wheels: dict[str, str], on_progress=None) -> dict:
    """Press Install Engine Packages for ``requirements`` with the job on its thread; what it showed."""
    import bpy

    deps, jobs, preferences = addon.common.deps, addon.common.jobs, addon.common.preferences
    deps.REQUIREMENTS.clear()
    deps.REQUIREMENTS.update({name: f"{name}==1.0" for name in requirements})
    deps.DOWNLOAD_MB.update({name: os.path.getsize(wheels[name]) / 1e6 for name in requirements})
    seen = []

    def listener(job):
        seen.append({"fraction": job.fraction, "text": job.text, "summary": jobs.summary(job),
                     "status_bar": jobs.draw_status_bar in bpy.types.STATUSBAR_HT_header._dyn_ui_initialize()})
        if on_progress is not None:
            on_progress(job)

    estimate = preferences.install_estimate("CPU")
    jobs.listeners.append(listener)
    started = time.monotonic()
    try:
        returned = sorted(bpy.ops.aim2pc.install_dependencies())
    except RuntimeError as error:
        returned = [f"raised: {error}"]
    while jobs.busy() and time.monotonic() - started < 120:
        jobs.poll()
        time.sleep(0.02)
    jobs.listeners.remove(listener)
    target = deps.user_site_packages()
    return {"returned": returned, "estimate": estimate, "seen": seen, "wall_s": time.monotonic() - started,
            "status": [jobs.status.level, jobs.status.text],
            "status_bar_after": jobs.draw_status_bar in bpy.types.STATUSBAR_HT_header._dyn_ui_initialize(),
            "installed": sorted(os.listdir(target)) if os.path.isdir(target) else [],
            "staging_left": os.path.exists(target + deps.STAGING_SUFFIX),
            "log": Path(deps.log_path()).read_text() if os.path.isfile(deps.log_path()) else None}


def driver(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--zip")
    parser.add_argument("--wheels")
    parser.add_argument("--report")
    args = parser.parse_args(argv)
    import bpy

    bpy.ops.extensions.package_install_files(filepath=args.zip, repo="user_default", enable_on_install=True)
    addon = importlib.import_module(f"{MODULE}.aim2pc_addon")
    deps, jobs = addon.common.deps, addon.common.jobs
    wheels = write_wheels(Path(args.wheels))
    deps.PIP_EXTRA_ARGS[:] = ["--no-index", "--find-links", args.wheels]  # offline: allowed without online access
    deps.NUMPY_MB = 0.0  # the test's packages pull in no numpy
    jobs.FORCE_ASYNC = True
    report = {"log_path": deps.log_path(), "target": deps.user_site_packages(create=True)}
    report["installed"] = install(addon, ["aim2pc_data_a", "aim2pc_data_b", "aim2pc_probe"], wheels)
    report["probe_file"] = importlib.import_module("aim2pc_probe").__file__

    def cancel_once_installing(job):
        if job.text.startswith("Installing"):
            jobs.cancel()

    report["cancelled"] = install(addon, ["aim2pc_bulk"], wheels, cancel_once_installing)

    # A real download from PyPI: pip's "Downloading NAME (SIZE)" lines read by the same progress.
    job = jobs.Job("download", None, None)
    download_log = Path(args.wheels).parent / "download.log"
    deps.run_pip(job, [*deps.python_command(), "-m", "pip", "download", "--no-cache-dir", "--no-deps", "-d",
                       str(Path(args.wheels).parent / "downloaded"), "plyfile==1.1"], deps.PipProgress(23e3),
                 str(download_log))
    messages = []
    while not job.queue.empty():
        messages.append(job.queue.get())
    report["download"] = {"messages": messages, "log": download_log.read_text()}
    Path(args.report).write_text(json.dumps(report, indent=1))
    return 0


# ----------------------------------------------------------------------------------------------
# Tests (pytest process: no bpy import here).

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # builds, installs and drives the extension, runs pip


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    from test_addon_extension import build_extension

    work = tmp_path_factory.mktemp("installer")
    extension_zip = build_extension(work / "aim2pc.zip")
    (work / "user").mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(work / "user"), PYTHONPATH="")
    result = subprocess.run([sys.executable, __file__, "--zip", str(extension_zip), "--wheels", str(work / "wheels"),
                             "--report", str(work / "report.json")], cwd=str(work), env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    return {**json.loads((work / "report.json").read_text()), "console": result.stdout + result.stderr}


def test_size_and_time_are_stated_before_it_starts(run):
    estimate = run["installed"]["estimate"]
    assert estimate == "Downloads about 4 MB (aim2pc_data_a 2 MB, aim2pc_data_b 2 MB): about 1 s at 5.2 MB/s"
    assert f"installing the engine's packages. {estimate}. pip's output: {run['log_path']}" in run["console"]


def test_progress_rises_to_done_with_the_package_named_in_the_status_bar(run):
    installed = run["installed"]
    assert installed["returned"] == ["FINISHED"] and installed["status"][0] == "INFO", installed["status"]
    fractions = [step["fraction"] for step in installed["seen"]]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0, fractions
    # By bytes: the first 2 MB wheel read is half the download, which fills 90 % of the bar; unpacking the rest.
    assert [round(fraction, 2) for fraction in fractions] == [0.45, 0.9, 0.9, 0.9, 1.0], fractions
    texts = [step["text"] for step in installed["seen"]]
    assert texts[:3] + texts[4:] == ["Reading aim2pc_data_a", "Reading aim2pc_data_b", "Reading aim2pc_probe",
                                     "Installed"], texts
    assert sorted(texts[3].removeprefix("Installing ").split(", ")) == ["aim2pc_data_a", "aim2pc_data_b",
                                                                        "aim2pc_probe"], texts  # pip's order
    assert installed["seen"][0]["summary"] == "45% Reading aim2pc_data_a"
    assert all(step["status_bar"] for step in installed["seen"])  # shown while it runs
    assert installed["status_bar_after"] is False  # and gone after


def test_pips_output_goes_to_the_log_not_the_console(run):
    log = run["installed"]["log"]
    assert run["log_path"] == os.path.join(os.path.dirname(run["target"]), "pip-install.log")
    assert "-m pip install" in log.splitlines()[0] and "Processing ./wheels/aim2pc_probe-1.0-py3-none-any.whl" in log
    assert "Successfully installed aim2pc_data_a-1.0 aim2pc_data_b-1.0 aim2pc_probe-1.0" in log
    assert log.rstrip().endswith("exit 0")
    assert "Successfully installed" not in run["console"] and "Processing" not in run["console"]


def test_installed_into_the_extensions_folder_through_a_staging_folder(run):
    installed = run["installed"]
    assert {"aim2pc_probe", "aim2pc_data_a", "aim2pc_data_b"} <= set(installed["installed"])
    assert run["probe_file"].startswith(run["target"])
    assert not installed["staging_left"]


def test_cancel_mid_install_terminates_pip_and_installs_nothing(run):
    cancelled = run["cancelled"]
    assert cancelled["returned"] == ["FINISHED"]  # started in the background
    assert cancelled["status"] == ["WARNING", "Package installation cancelled: nothing was installed"]
    assert cancelled["seen"][-1]["text"] == "Installing aim2pc_bulk"
    log = cancelled["log"].rstrip()
    assert log.endswith("cancelled: pip terminated") and "Successfully installed" not in log, log[-400:]
    assert not any(name.startswith("aim2pc_bulk") for name in cancelled["installed"]), cancelled["installed"]
    assert not cancelled["staging_left"]
    assert cancelled["wall_s"] < 60


def test_a_real_download_is_read_by_its_size(run):
    """Needs PyPI (plyfile's 23 kB wheel): the bar moves when pip's next line says the download is done."""
    messages = run["download"]["messages"]
    started = messages.index(["detail", "Downloading plyfile (23 kB)"])
    assert messages[started + 1:started + 4] == [["progress", [0, 100]], ["detail", "Downloading plyfile (23 kB)"],
                                                 ["progress", [90, 100]]], run["download"]["log"]


if __name__ == "__main__":
    sys.exit(driver(sys.argv[1:]))
