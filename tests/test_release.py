"""The release build (tools/build_extension.py) without a network: the manifest it writes for a set of wheels,
the checks that refuse an incomplete set, the pins against requirements.txt, and a real --split-platforms
build of the extension with small stand-in wheels, each zip validated by Blender's own validator."""
from __future__ import annotations

import importlib.util
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.blender  # Blender's extension builder and validator, from the bpy module


def load_tool():
    spec = importlib.util.spec_from_file_location("build_extension", REPO / "tools" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


tool = load_tool()
PURE = {"plyfile", "trimesh", "tqdm", "laspy"}  # as on PyPI: one py3-none-any wheel each
WHEEL_TAGS = {"linux-x64": "manylinux_2_17_x86_64.manylinux2014_x86_64", "windows-x64": "win_amd64",
              "macos-arm64": "macosx_11_0_arm64", "macos-x64": "macosx_10_9_x86_64"}


def bundle_names() -> list[str]:
    """Wheel file names as the fetch step leaves them: a binary wheel per platform, one pure wheel, and a
    pure dependency (affine, rasterio's)."""
    names = ["affine-3.0.1-py3-none-any.whl"]
    for pin in tool.BUNDLED:
        name, version = pin.split("==")
        stem = name.replace("-", "_")
        if name in PURE:
            names.append(f"{stem}-{version}-py3-none-any.whl")
        else:
            names += [f"{stem}-{version}-cp311-cp311-{tag}.whl" for tag in WHEEL_TAGS.values()]
    return sorted(names)


def write_wheels(folder: Path, names: list[str]) -> Path:
    """Stand-in wheels: zips with one module each (the builder copies them, it does not install them)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        with zipfile.ZipFile(folder / name, "w") as wheel:
            wheel.writestr(f"{name.split('-')[0]}.py", "")
    return folder


def test_release_manifest_is_valid_and_lists_each_platforms_wheels(tmp_path):
    ext = tool.blender_ext()
    names = bundle_names()
    write_wheels(tmp_path / "wheels", names)
    text = tool.release_manifest((REPO / "blender_manifest.toml").read_text(), names, ext)
    data = tomllib.loads(text)
    assert not isinstance(ext.pkg_manifest_from_dict_and_validate_all_errros(data, from_repo=False, strict=True),
                          list), "Blender's validator refuses the release manifest"
    assert data["platforms"] == list(tool.PLATFORMS)
    assert [(tmp_path / path).is_file() for path in data["wheels"]] == [True] * len(names)
    assert data["build"] == tomllib.loads((REPO / "blender_manifest.toml").read_text())["build"]  # kept whole
    for platform, tag in WHEEL_TAGS.items():
        chosen = tool.platform_wheels(names, platform, ext)
        binary = [name for name in chosen if not name.endswith("-none-any.whl")]
        assert binary and all(name.endswith(f"-{tag}.whl") for name in binary), (platform, binary)
        assert len(chosen) == len({tool.distribution(name) for name in chosen}) == len(tool.BUNDLED) + 1


@pytest.mark.parametrize("change, problem", [
    (lambda names: [n for n in names if not (n.startswith("scipy") and "arm64" in n)],
     "macos-arm64: 0 wheels of scipy (one needed)"),
    (lambda names: names + ["numpy-1.26.4-cp311-cp311-win_amd64.whl"], "Blender provides numpy"),
    (lambda names: [n.replace("pyproj-3.6.1", "pyproj-3.7.0") for n in names], "pyproj is pinned to 3.6.1"),
    (lambda names: [n.replace("laspy-2.5.4-py3", "laspy-2.5.4-cp312") for n in names], "not a wheel for CPython 3.11"),
])
def test_an_incomplete_bundle_is_refused_with_the_reason(change, problem):
    with pytest.raises(ValueError, match=problem.replace("(", r"\(").replace(")", r"\)")):
        tool.release_manifest((REPO / "blender_manifest.toml").read_text(), change(bundle_names()))


def test_pins_are_within_requirements_and_cover_all_but_torch():
    from packaging.requirements import Requirement

    wanted = {}
    for line in (REPO / "requirements.txt").read_text().splitlines():
        if line.split("#")[0].strip():
            requirement = Requirement(line.split("#")[0].strip())
            wanted[tool.normalised(requirement.name)] = requirement.specifier
    pinned = {tool.normalised(pin.split("==")[0]): pin.split("==")[1] for pin in tool.BUNDLED}
    assert set(pinned) == set(wanted) - {"torch", "numpy"}
    assert [name for name, version in pinned.items() if version not in wanted[name]] == []
    assert tool.NUMPY.split("==")[1] in wanted["numpy"]


def test_the_checkouts_manifest_lists_no_wheels():
    data = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    assert "wheels" not in data and "platforms" not in data


@pytest.mark.slow
def test_split_platform_build_gives_valid_zips_with_their_platforms_wheels(tmp_path, capsys):
    names = bundle_names()
    zips = tool.build(tmp_path / "dist", write_wheels(tmp_path / "wheels", names))
    assert sorted(zips) == sorted(tool.PLATFORMS)
    for platform, path in zips.items():
        inside = zipfile.ZipFile(path).namelist()
        assert sorted(Path(n).name for n in inside if n.endswith(".whl")) == tool.platform_wheels(names, platform)
        assert "engine/pipeline.py" in inside and "aim2pc_addon/__init__.py" in inside
        assert f"platforms = [\"{platform}\"]" in zipfile.ZipFile(path).read("blender_manifest.toml").decode()
    assert capsys.readouterr().out.count("validates") == 4
    assert not list((tmp_path / "dist").glob("aim2pc_release_*"))  # the staged copy is gone


def test_host_platform_names_a_built_zip():
    assert tool.host_platform("linux", "x86_64") == "linux-x64"
    assert tool.host_platform("win32", "AMD64") == "windows-x64"
    assert tool.host_platform("darwin", "arm64") == "macos-arm64"
    assert tool.host_platform("darwin", "x86_64") == "macos-x64"
    with pytest.raises(SystemExit, match="linux-arm64"):
        tool.host_platform("linux", "aarch64")


# Two real pins: a binary wheel for each platform and a pure one (which pulls in numpy, dropped). The full set
# is 558 MB of wheels, too much for a test: `python tools/build_extension.py dist/ --install-check` builds it.
SMALL_BUNDLE = ("mapbox-earcut==1.0.3", "plyfile==1.1")


@pytest.mark.slow
def test_real_wheels_build_every_platforms_zip_and_the_hosts_installs_and_enables(tmp_path, capsys):
    """Needs PyPI: the fetch downloads each platform's wheels of SMALL_BUNDLE (about 0.5 MB)."""
    tool.fetch(tmp_path / "wheels", SMALL_BUNDLE)
    names = sorted(path.name for path in (tmp_path / "wheels").glob("*.whl"))
    assert [name for name in names if name.startswith("plyfile")] == ["plyfile-1.1-py3-none-any.whl"]
    assert len([name for name in names if name.startswith("mapbox_earcut-1.0.3-cp311-")]) == 4, names
    zips = tool.build(tmp_path / "dist", tmp_path / "wheels", SMALL_BUNDLE)
    assert sorted(zips) == sorted(tool.PLATFORMS)
    assert capsys.readouterr().out.count("validates") == 4
    for platform, path in zips.items():
        inside = sorted(Path(n).name for n in zipfile.ZipFile(path).namelist() if n.endswith(".whl"))
        assert len(inside) == 2 and "plyfile-1.1-py3-none-any.whl" in inside, (platform, inside)
        assert inside == tool.platform_wheels(names, platform)
    report = tool.install_check(zips[tool.host_platform()], SMALL_BUNDLE)
    assert report["enabled"] and sorted(report["found"]) == ["mapbox_earcut", "plyfile"]
    assert all(origin.startswith(report["local"]) for origin in report["found"].values()), report
    assert "installed, enabled at the next start; 2 packages import from its bundled wheels" in capsys.readouterr().out
