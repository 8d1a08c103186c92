"""The Blender extension end to end, with Blender's own builder and the real bpy module (no mocks).

The zip is built and validated with ``blender_ext.py`` from the bpy wheel.
Then one subprocess (BLENDER_USER_RESOURCES must be set before bpy is
imported) installs and enables it in a temporary user folder, runs every
scenario the issue names and writes what it found as JSON; the tests below
assert on that. The subprocess is this file run as a script (``driver``).
Runs take a few seconds each: a tiny untrained checkpoint, 1,500 points and
3 sampler steps, unless the trained default checkpoint is bundled, in which
case the reconstructed cloud itself must also land on the mask.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXTENSION_ID = "aim2pc"
MODULE = f"bl_ext.user_default.{EXTENSION_ID}"
WIDTH, HEIGHT = 160, 120
POINTS, STEPS = 1500, 3


def blender_ext_path() -> Path:
    spec = importlib.util.find_spec("bpy")
    root = Path(spec.submodule_search_locations[0])
    found = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise FileNotFoundError(f"blender_ext.py not found under {root}")
    return found[-1]


def run_blender_ext(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(blender_ext_path()), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def build_extension(path: Path) -> Path:
    """The extension zip built from this checkout with Blender's own builder, at ``path``."""
    built = run_blender_ext("build", "--source-dir", str(REPO), "--output-filepath", str(path))
    assert built.returncode == 0, built.stdout + built.stderr
    return path


def write_inputs(folder: Path) -> dict:
    """A small synthetic aerial photo of an L-shaped building, its mask, an empty mask, a probe wheel."""
    import cv2
    import numpy as np

    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    mask[25:95, 30:90] = 255
    mask[60:95, 90:135] = 255
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    image[:] = (70, 110, 60)  # grass (BGR)
    image[mask > 0] = (60, 70, 160)  # red roof
    cv2.line(image, (45, 60), (75, 60), (200, 210, 220), 2)  # a ridge
    cv2.line(image, (75, 60), (125, 78), (200, 210, 220), 2)
    paths = {"image": folder / "house.png", "mask": folder / "house_mask.png", "empty": folder / "empty_mask.png"}
    cv2.imwrite(str(paths["image"]), image)
    cv2.imwrite(str(paths["mask"]), mask)
    cv2.imwrite(str(paths["empty"]), np.zeros_like(mask))
    # Ground with no building: the roof network's presence head refuses it when no mask is given
    from engine.data.realworld import synthetic_negatives

    (grass,) = [pixels for kind, pixels in synthetic_negatives(5, seed=0) if kind == "grass"]
    paths["grass"] = folder / "grass.png"
    cv2.imwrite(str(paths["grass"]), grass[..., ::-1])
    paths["wheels"] = folder / "wheels"
    write_probe_wheel(paths["wheels"])
    paths["example"] = REPO / "examples" / "l_house.jpg"  # a photo the roof network reads (automatic mask)
    paths["example_mask"] = REPO / "examples" / "l_house_mask.png"
    # Ten generated houses under one sun (azimuth 137, elevation 35 degrees) with their shadows, as one block
    from bench.results.heights import compose_block

    paths["shadow_block"], paths["shadow_footprints"] = compose_block(REPO / "tests" / "data" / "shadow_block",
                                                                      folder / "shadow_block")
    # One of them alone, whose shadow the reader takes (the bundled example's says walls of 1 m: refused)
    paths["shadow_house"] = REPO / "tests" / "data" / "shadow_block" / "syn44_000000.jpg"
    paths["shadow_house_mask"] = REPO / "tests" / "data" / "shadow_block" / "syn44_000000_mask.png"
    return {key: str(value) for key, value in paths.items()}


def write_probe_wheel(folder: Path) -> None:
    """A minimal pure-Python wheel, so the installer can run pip for real without a network."""
    import base64
    import hashlib

    folder.mkdir(parents=True, exist_ok=True)
    files = {
        "aim2pc_probe/__init__.py": "VALUE = 42\n",
        "aim2pc_probe-1.0.dist-info/METADATA": "Metadata-Version: 2.1\nName: aim2pc-probe\nVersion: 1.0\n",
        "aim2pc_probe-1.0.dist-info/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
                                             "Tag: py3-none-any\n",
    }
    record = []
    for name, text in files.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(text.encode()).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(text.encode())}")
    record.append("aim2pc_probe-1.0.dist-info/RECORD,,")
    files["aim2pc_probe-1.0.dist-info/RECORD"] = "\n".join(record) + "\n"
    with zipfile.ZipFile(folder / "aim2pc_probe-1.0-py3-none-any.whl", "w") as wheel:
        for name, text in files.items():
            wheel.writestr(name, text)


# ----------------------------------------------------------------------------------------------
# Tests (pytest process: no bpy import here).

import pytest  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # builds, installs and drives the extension


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory) -> Path:
    return build_extension(tmp_path_factory.mktemp("build") / "aim2pc.zip")


def run_driver(script: str, extension_zip: Path, work: Path) -> dict:
    """Run a test file's driver in a fresh Python with a temporary Blender user folder; its JSON report.

    The driver gets --zip, --inputs (write_inputs in ``work``), --work and --report.
    """
    inputs = write_inputs(work)
    user = work / "user"
    user.mkdir()
    report = work / "report.json"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), PYTHONPATH="")
    result = subprocess.run([sys.executable, script, "--zip", str(extension_zip), "--inputs",
                             json.dumps(inputs), "--work", str(work), "--report", str(report)],
                            cwd=str(work), env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0 and report.is_file(), (result.stdout[-4000:] + result.stderr[-4000:])
    return json.loads(report.read_text())


@pytest.fixture(scope="module")
def scenario(extension_zip, tmp_path_factory) -> dict:
    started = time.monotonic()
    data = run_driver(__file__, extension_zip, tmp_path_factory.mktemp("scenario"))
    data["wall_s"] = time.monotonic() - started
    return data


def test_zip_holds_only_the_addon_and_the_engine_with_every_model(extension_zip):
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "__init__.py" in names and "blender_manifest.toml" in names
    assert "aim2pc_addon/__init__.py" in names and "engine/pipeline.py" in names
    for name in names:
        assert name in ("__init__.py", "blender_manifest.toml") or name.startswith(("aim2pc_addon/", "engine/")), name
        assert "__pycache__" not in name and not name.endswith(".pyc"), name
    # Everything under engine/models/ goes in (once only two of the three models did, and the installed
    # extension could not read heights): every file there but hidden ones (.gitattributes, half-written ones).
    models = REPO / "engine" / "models"
    present = [path.relative_to(REPO).as_posix() for path in models.rglob("*") if path.is_file()
               and not any(part.startswith(".") or part == "__pycache__" for part in path.relative_to(models).parts)]
    assert sorted(n for n in names if n.startswith("engine/models/") and not n.endswith("/")) == sorted(present)


def test_zip_holds_the_shipped_pipeline_whole(extension_zip):
    """Every component the shipped pipeline's index names is in the zip, byte for byte (its sha256), with its
    model card; so is the index. The release build checks the same (tools/build_extension.models_problems)."""
    import hashlib

    folder = REPO / "engine" / "models" / "aim2pc"
    index = json.loads((folder / "model_index.json").read_text())
    assert sorted(index["components"]) == ["height_correction", "refinement", "roofnet", "scheduler"]
    with zipfile.ZipFile(extension_zip) as archive:
        names = set(archive.namelist())
        assert archive.read("engine/models/aim2pc/model_index.json") == (folder / "model_index.json").read_bytes()
        for name, entry in index["components"].items():
            member = f"engine/models/aim2pc/{entry['file']}"
            assert member in names, name
            assert hashlib.sha256(archive.read(member)).hexdigest() == entry["sha256"], member
            assert f"engine/models/aim2pc/{entry['card']}" in names, name
    spec = importlib.util.spec_from_file_location("build_extension_for_test", REPO / "tools" / "build_extension.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.models_problems(extension_zip) == []


def test_zip_validates(extension_zip):
    result = run_blender_ext("validate", str(extension_zip))
    assert result.returncode == 0, result.stdout + result.stderr


def test_manifest_excludes_everything_else():
    spec = importlib.util.spec_from_file_location("blender_ext_for_test", blender_ext_path())
    blender_ext = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(blender_ext)
    import tomllib

    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    assert manifest["blender_version_min"] == "4.2.0"
    match = blender_ext.PathPatternMatch(manifest["build"]["paths_exclude_pattern"])
    excluded = ["tests/", "bench/", "docs/", "data/", "runs/", "README.md", "requirements.txt", ".git/",
                "engine/__pycache__/", "aim2pc_addon/__pycache__/", "aim2pc_addon/x.pyc", "pytest.ini",
                "engine/__pycache__/camera.cpython-311.pyc", "engine/models/.gitattributes",
                "engine/models/.aim2pc.x1y2.part/", "engine/models/aim2pc/.model_index.json.x1y2.part"]
    # Everything under engine/models/: the shipped pipeline folder whole, and any other a user saves there.
    included = ["__init__.py", "aim2pc_addon/", "aim2pc_addon/scene.py", "engine/", "engine/pipeline.py",
                "engine/models/", "engine/models/aim2pc/", "engine/models/aim2pc/model_index.json",
                "engine/models/aim2pc/aim2pc_default.pt", "engine/models/aim2pc/roofnet_default.pt",
                "engine/models/aim2pc/height_correction.pt", "engine/models/aim2pc/scheduler.json",
                "engine/models/aim2pc/height_correction.md", "engine/models/mine/model_index.json"]
    assert [p for p in excluded if not match.test_path(p)] == []
    assert [p for p in included if match.test_path(p)] == []


def test_the_shipped_pipeline_loads_whole_from_the_installed_extension(scenario):
    shipped = scenario["shipped_pipeline"]
    assert shipped["folder"].startswith(scenario["install"]["extension_dir"])
    assert shipped["refinement"].startswith(shipped["folder"])
    assert shipped["roofnet"] and shipped["height_correction"]
    assert shipped["scheduler"] == ["ddim", 1]
    assert shipped["cards"] == ["height_correction", "refinement", "roofnet", "scheduler"]


def test_reconstruct_with_a_sun_elevation_reads_and_corrects_the_heights(scenario):
    """The installed extension holds the height correction: a Sun Elevation at true size with the Height
    Correction "learned" reads a generated house's heights from its shadow and moves them by the correction (it once
    failed: "cannot read the height correction")."""
    case = scenario["sun_heights"]
    assert case["raised"] is None and case["result"] == ["FINISHED"], case
    assert case["source"] == "image" and "correction" in case["cues"], case


def test_import_city_block_with_a_sun_elevation_reads_heights_from_the_installed_extension(scenario):
    """Import City Block with a Sun Elevation and the Height Correction "learned" from the installed extension:
    the azimuth solved from the block's shadows, most buildings' heights read from the image and corrected (it
    once failed: "cannot read the height correction")."""
    case = scenario["block_sun_heights"]
    assert case["raised"] is None and case["result"] == ["FINISHED"], case
    assert case["sun"]["azimuth_from"] == "image" and abs(case["sun"]["azimuth_deg"] - 137.0) < 5.0, case
    read = [cues for source, cues in zip(case["sources"], case["cues"]) if source == "image"]
    # corrected where the reading lies inside the correction's training range (engine.heights.correction)
    assert len(read) >= 7 and sum("correction" in cues for cues in read) >= len(read) // 2, case


def test_installs_and_enables(scenario):
    assert scenario["install"]["enabled"], scenario["install"]
    assert sorted(scenario["install"]["files"]) == ["__init__.py", "aim2pc_addon", "blender_manifest.toml", "engine"]
    assert scenario["install"]["panel_category"] == "AIM2PC"
    assert scenario["install"]["engine_package"] == f"{MODULE}.engine"
    # The engine comes from the installed extension, not from this checkout.
    assert scenario["install"]["engine_file"].startswith(scenario["install"]["extension_dir"])


def test_reconstruct_builds_the_collection(scenario):
    built = scenario["built"]
    assert built["result"] == ["FINISHED"]
    assert built["collection"] == "house"
    assert built["in_scene"]
    assert sorted(built["roles"]) == ["camera", "cloud", "mask", "mesh", "photo"]
    assert built["mask_plane"] == {"hidden": True, "source": "given", "iou_with_input": 1.0}
    assert built["point_count"] == POINTS
    assert built["height_attribute"] == {"domain": "POINT", "type": "FLOAT"}
    assert built["height_is_z"] < 1e-4
    assert built["evaluated_points"] in (None, POINTS)
    assert built["material_uses_height"]
    assert built["mesh_polygons"] > 0


def test_automatic_mask_a_mask_passed_back_and_a_drawn_outline(scenario):
    automatic = scenario["automatic"]
    for case in ("automatic", "passed_back", "outline"):
        assert automatic[case]["raised"] is None and automatic[case]["collections"] == 1, automatic[case]
        assert automatic[case]["hidden"]
    # The roof network's mask of the example photo, kept in the collection, is the building.
    # (0.75 on this procedural photo, see tests/test_roof.py).
    assert automatic["automatic"]["source"] == "network" and automatic["automatic"]["iou_with_truth"] >= 0.7
    # Given back as the Mask Image, it is used unchanged; a drawn L outline becomes the footprint.
    assert automatic["passed_back"]["source"] == "given" and automatic["passed_back"]["iou_with_passed_mask"] == 1.0
    # (cv2.fillPoly also fills the pixels the outline's edges touch: a ring of about half a pixel.)
    assert automatic["outline"]["source"] == "given" and automatic["outline"]["iou_with_truth"] > 0.95


def test_fitted_camera_reprojects_onto_the_mask(scenario):
    built = scenario["built"]
    assert built["camera"]["type"] == "ORTHO"
    assert built["resolution"] == [WIDTH, HEIGHT]
    assert built["scene_camera"] == built["camera"]["name"]
    assert built["camera"]["background_image"] == "house.png"
    # Through the Blender camera, a building-frame point lands where the engine's fitted camera puts it.
    assert built["reprojection_error_px"] < 1e-3
    # Algorithm 1 fitted the reconstructed cloud's box to the mask's.
    assert built["fit_bbox_iou"] > 0.93
    # A cloud standing on the footprint projects onto the mask.
    assert built["footprint_iou"] > 0.9
    if built["trained"]:
        # The reconstructed cloud itself, through the same camera: this also measures the model
        # (an early training snapshot scored 0.81 here), so the bar is lower than the camera's.
        assert built["cloud_iou"] > 0.75


def test_photo_plane_matches_the_image_and_footprint(scenario):
    built = scenario["built"]
    assert built["plane_bounds"] == pytest.approx([0.0, -HEIGHT, 0.0, WIDTH, 0.0, 0.0], abs=1e-4)
    assert built["plane_uv_top_left"] == pytest.approx([0.0, 1.0])


def test_true_size_with_a_ground_sampling_distance(scenario):
    metric = scenario["metric"]
    assert metric["collection"] == "house.001"
    assert metric["plane_bounds"] == pytest.approx([0.0, -HEIGHT * 0.5, 0.0, WIDTH * 0.5, 0.0, 0.0], abs=1e-4)
    assert metric["scale_to_pixels"] == pytest.approx(0.5, rel=1e-3)
    assert metric["reprojection_error_px"] < 0.75
    assert metric["undo"] == {"removed": True, "restored": True}


def test_cancel_mid_run_leaves_the_scene_unchanged(scenario):
    cancelled = scenario["cancel_sync"]
    assert cancelled["result"] == ["CANCELLED"]
    assert cancelled["unchanged"]
    assert cancelled["steps_seen"] == 1
    assert cancelled["status"][0] == "WARNING" and "cancelled at step 1" in cancelled["status"][1]


def test_missing_image_empty_mask_and_a_photo_with_no_building_are_reported(scenario):
    for key, words in (("missing_image", "not found"), ("empty_mask", "empty"),
                       ("no_building", "no building found at the centre")):
        case = scenario[key]
        assert case["unchanged"], key
        assert case["raised"] and words in case["raised"], case
        assert case["status"][0] == "ERROR" and words in case["status"][1], case


def test_sampler_steps_the_checkpoint_cannot_take_are_refused(scenario):
    case = scenario["unsupported_steps"]
    assert case["menu"] == [["0", "Start only (0)"], ["1", "Refine (1)"]]
    assert case["unchanged"] and case["raised"]
    assert case["status"] == ["ERROR", "Sampler Steps 20 is not supported by this checkpoint: it takes 0 or 1 steps"]


def test_a_build_failing_midway_removes_what_it_made(scenario):
    failure = scenario["build_failure"]
    assert failure["raised"] and "cannot read" in failure["raised"]
    assert failure["unchanged"]


def test_background_thread_path(scenario):
    threaded = scenario["threaded"]
    assert threaded["returned"] == ["CANCELLED"]  # started; nothing built yet
    assert threaded["busy_after_start"] and threaded["timer_registered"]
    assert threaded["unchanged_while_running"]
    assert threaded["worker_thread"] != threaded["main_thread"]
    assert threaded["listener_threads"] == [threaded["main_thread"]]
    assert threaded["second_job_refused"]
    assert threaded["collection"] == "house.002" and threaded["point_count"] == POINTS
    assert threaded["undo"] == {"removed": True, "restored": True}  # built as one undo step from the timer
    cancelled = scenario["threaded_cancel"]
    assert cancelled["unchanged"] and cancelled["status"][0] == "WARNING"


def test_dependency_installer_and_existing_environment(scenario):
    deps = scenario["deps"]
    assert deps["missing_with_torch_present"] == []
    command = deps["command"]
    assert command[0] == deps["python"]
    assert command[command.index("-m"):command.index("-m") + 3] == ["-m", "pip", "install"]
    assert command[command.index("--target") + 1] == deps["target"]
    assert deps["target"].endswith(os.path.join(".user", "user_default", EXTENSION_ID, "site-packages"))
    assert "torch==2.13.0" in command and not any(part.startswith("numpy") for part in command)
    assert deps["online_access"] is False  # the bpy module runs offline
    returned, raised, (level, text) = deps["refusal"]
    assert returned is None and "online access is off" in raised and level == "ERROR" and "\n" not in text
    assert deps["refusal_when_online"] == ""
    assert deps["install_result"] == ["FINISHED"], deps
    assert deps["probe_value"] == 42 and deps["probe_file"].startswith(deps["target"])
    assert deps["shadowing_numpy_removed"]
    assert deps["numpy_is_blenders"]
    assert deps["missing_message"].startswith("Missing Python packages: aim2pc_probe")
    assert deps["python_path_added"]


def test_exported_training_data_is_what_the_engine_prepares(scenario):
    export = scenario["export"]
    assert export["returned"] == ["FINISHED"] and export["unchanged"], export
    assert export["files"] == ["dt_roof_image/Modelled_House.jpg", "dt_roof_label/Modelled_House.faces",
                               "dt_roof_label/Modelled_House.verts", "masks/Modelled_House.png",
                               "meta/Modelled_House.json", "points/Modelled_House.npy", "res_obj/Modelled_House.obj"]
    from engine.data.prepare import prepare_building

    arrays, entry = prepare_building(Path(export["folder"]), "Modelled_House", points=2000)
    # 8 x 5 m at 0.05 m per pixel, plus the 16-pixel margin on each side.
    assert (entry["width"], entry["height"]) == (160 + 32, 100 + 32)
    assert entry["cameras"]["orthographic"]["passed"]
    assert arrays["mask"].sum() > 0
    # The mesh stands 5 m = 100 px tall in the dataset's pixel units.
    assert arrays["points"][:, 2].ptp() * entry["radius"] == pytest.approx(100.0, rel=0.02)


def test_unregister_leaves_nothing_behind(scenario):
    gone = scenario["unregistered"]
    assert gone["disabled"]
    assert gone["classes"] == []
    assert not gone["scene_property"]
    assert not gone["timer"]
    assert gone["handlers"] == []
    assert gone["added_paths"] == []


# ----------------------------------------------------------------------------------------------
# The driver: runs inside a fresh Python where bpy is imported after BLENDER_USER_RESOURCES is set.

def driver_arguments(argv):
    """The arguments run_driver passes (parsed) and the inputs they name."""
    import argparse

    parser = argparse.ArgumentParser()
    for name in ("--zip", "--inputs", "--work", "--report"):
        parser.add_argument(name)
    args = parser.parse_args(argv)
    return args, json.loads(args.inputs)


def driver(argv) -> int:  # noqa: C901 - one linear script of scenarios
    import importlib
    import threading

    args, inputs = driver_arguments(argv)
    work = Path(args.work)

    import bpy
    import numpy as np
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    report: dict = {}
    main_thread = threading.get_ident()

    result = bpy.ops.extensions.package_install_files(filepath=args.zip, repo="user_default",
                                                      enable_on_install=True)
    addon = importlib.import_module(f"{MODULE}.aim2pc_addon")
    jobs, deps, bridge = addon.common.jobs, addon.common.deps, addon.common.bridge
    extension_dir = str(Path(importlib.import_module(MODULE).__file__).parent)
    engine_pipeline = importlib.import_module(f"{MODULE}.engine.pipeline")
    report["install"] = {
        "result": sorted(result),
        "enabled": MODULE in bpy.context.preferences.addons,
        "files": sorted(os.listdir(extension_dir)),
        "extension_dir": extension_dir,
        "panel_category": bpy.types.AIM2PC_PT_reconstruct.bl_category,
        "engine_package": bridge.ENGINE_PACKAGE,
        "engine_file": engine_pipeline.__file__,
    }

    config = importlib.import_module(f"{MODULE}.engine.nets.config")
    checkpoints = importlib.import_module(f"{MODULE}.engine.nets.checkpoints")
    default_checkpoint = checkpoints.DEFAULT_CHECKPOINT  # the installed pipeline folder's, as its index names it
    trained = default_checkpoint.is_file()
    # The shipped pipeline loads whole from the installed extension: every component, its hash checked.
    shipped = engine_pipeline.ReconstructionPipeline.from_pretrained()
    report["shipped_pipeline"] = {
        "folder": str(checkpoints.SHIPPED), "refinement": str(default_checkpoint),
        "roofnet": shipped.roofnet is not None, "height_correction": shipped.height_correction is not None,
        "scheduler": [shipped.scheduler_settings.sampler, shipped.scheduler_settings.steps],
        "cards": sorted(shipped.cards)}
    del shipped
    if trained:
        # The bundled model takes one reverse step; cancelling mid-run needs several, so the scenarios run
        # its weights as a denoiser from t = STEPS (a configuration that takes 0 to STEPS steps).
        trained_model, payload = checkpoints.load_model(default_checkpoint)
        cfg = config.ModelConfig.from_dict({**payload["config"], "objective": "denoise", "start_t": STEPS,
                                            "sampler_steps": STEPS})
        checkpoint = str(work / "default_from_t3.pt")
        checkpoints.save_checkpoint(checkpoint, trained_model, cfg)
    else:
        import torch

        denoiser = importlib.import_module(f"{MODULE}.engine.nets.denoiser")
        torch.manual_seed(0)
        # Untrained, the network's output is zero and x0 = c_skip * x: starting the reverse process at
        # t = 1, where c_skip is 0.9992, the cloud is the mask's hip-roof prior, a known building to check.
        cfg = config.get_config("aim2pc", start_t=1)
        checkpoint = str(work / "tiny.pt")
        checkpoints.save_checkpoint(checkpoint, denoiser.build_model(cfg), cfg)

    bpy.ops.ed.undo_push(message="driver start")  # background mode starts with the undo system off
    # Undo replaces bpy data: never keep a scene or its settings across an undo, fetch them each time.

    def snapshot() -> dict:
        scene = bpy.context.scene
        data = {name: sorted(item.name for item in getattr(bpy.data, name))
                for name in ("objects", "meshes", "materials", "node_groups", "images", "cameras", "collections",
                             "lights", "worlds", "scenes")}
        data["children"] = sorted(c.name for c in scene.collection.children)
        data["camera"] = scene.camera.name if scene.camera else None
        data["resolution"] = [scene.render.resolution_x, scene.render.resolution_y]
        return data

    def configure(image=inputs["image"], mask=inputs["mask"], gsd=None, make_mesh=False):
        settings = bpy.context.scene.aim2pc
        settings.image, settings.mask, settings.checkpoint = image, mask or "", checkpoint
        settings.points, settings.steps, settings.seed = POINTS, STEPS, 0
        settings.use_gsd, settings.gsd = gsd is not None, gsd or 0.1
        settings.make_mesh = make_mesh
        settings.setup_camera = True  # off by default: these scenarios look through the fitted camera

    def call(op):
        try:
            return sorted(op()), None
        except RuntimeError as error:
            return None, str(error)

    def status():
        return [jobs.status.level, jobs.status.text]

    mask = np.asarray(__import__("cv2").imread(inputs["mask"], 0) > 127)

    def project(camera, points):
        scene = bpy.context.scene
        pixels = []
        for x, y, z in points:
            ndc = world_to_camera_view(scene, camera, Vector((x, y, z)))
            pixels.append((ndc.x * scene.render.resolution_x, (1.0 - ndc.y) * scene.render.resolution_y))
        return np.array(pixels)

    def silhouette_iou(pixels):
        import cv2

        hits = np.zeros(mask.shape, np.uint8)
        cols = np.floor(pixels[:, 0]).astype(int)
        rows = np.floor(pixels[:, 1]).astype(int)
        inside = (cols >= 0) & (cols < mask.shape[1]) & (rows >= 0) & (rows < mask.shape[0])
        hits[rows[inside], cols[inside]] = 1
        # Close the gaps between points: a kernel of about four point spacings over the footprint
        # (9 px for 1,500 points on this mask: the hip-roof prior's own cloud then scores 1.0).
        spacing = np.sqrt(mask.sum() / max(len(pixels), 1))
        size = 2 * int(np.ceil(2 * spacing)) + 1
        hits = cv2.morphologyEx(hits, cv2.MORPH_CLOSE, np.ones((size, size), np.uint8)).astype(bool)
        return float((hits & mask).sum() / max((hits | mask).sum(), 1))

    def used_mask(collection):
        """The mask plane of a built collection: its image as a boolean array, and how it is shown."""
        plane = collection.objects[f"{collection.name} mask"]
        texture = next(n for n in plane.data.materials[0].node_tree.nodes if n.bl_idname == "ShaderNodeTexImage")
        used = addon.reconstruct.operators.image_mask(texture.image)
        return used, {"hidden": plane.hide_viewport and plane.hide_render, "source": plane["aim2pc_mask_source"]}

    def iou(a, b):
        return round(float((a & b).sum() / max((a | b).sum(), 1)), 4)

    def describe(collection, units):
        scene = bpy.context.scene
        objects = {o.name[len(collection.name) + 1:]: o for o in collection.objects}
        cloud, camera, plane = objects["cloud"], objects["camera"], objects["photo"]
        points = np.array([tuple(v.co) for v in cloud.data.vertices])
        height = cloud.data.attributes.get("height")
        heights = np.array([d.value for d in height.data]) if height else np.zeros(0)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = cloud.evaluated_get(depsgraph)
        evaluated_points = None
        if hasattr(evaluated, "evaluated_geometry"):
            geometry = evaluated.evaluated_geometry()
            if geometry.pointcloud is not None:
                evaluated_points = len(geometry.pointcloud.points)
        # Pixel-exact check: through the Blender camera a building-frame point lands where the engine's
        # fitted camera (kept on the object) puts it, at any height.
        Letterbox = importlib.import_module(f"{MODULE}.engine.core.camera").Letterbox
        project_numpy = importlib.import_module(f"{MODULE}.engine.nets.projection").project_numpy

        rng = np.random.default_rng(1)
        probe = np.column_stack([rng.uniform(0, WIDTH, 200), -rng.uniform(0, HEIGHT, 200),
                                 rng.uniform(0, 150, 200)]) * units
        centroid, radius = np.array(camera["aim2pc_centroid"]), camera["aim2pc_radius"]
        uv, _ = project_numpy((probe - centroid) / radius, np.array(camera["aim2pc_translation"]))
        expected = np.column_stack(Letterbox(width=WIDTH, height=HEIGHT).to_source(uv[:, 0], uv[:, 1]))
        error = float(np.abs(project(camera, probe) - expected).max())
        fit_bbox_iou = camera.get("aim2pc_fit_bbox_iou", 0.0)
        rows, cols = np.nonzero(mask)
        footprint = np.column_stack([cols + rng.random(len(cols)), -(rows + rng.random(len(rows))),
                                     rng.uniform(0, 145, len(rows))]) * units
        corners = np.array([tuple(plane.matrix_world @ v.co) for v in plane.data.vertices])
        uv_layer = plane.data.uv_layers.active.data
        top_left = next(uv_layer[loop.index].uv for loop in plane.data.loops
                        if np.allclose(plane.data.vertices[loop.vertex_index].co[:2], (0.0, 0.0)))
        material = cloud.modifiers["AIM2PC Points"].node_group
        radius_ok = any(item.name == "Radius" for item in material.interface.items_tree)
        height_material = cloud.data.materials[0]
        uses_height = any(n.bl_idname == "ShaderNodeAttribute" and n.attribute_name == "height"
                          for n in height_material.node_tree.nodes)
        info = {
            "collection": collection.name,
            "in_scene": collection.name in scene.collection.children,
            "roles": sorted(objects),
            "point_count": len(cloud.data.vertices),
            "height_attribute": {"domain": height.domain, "type": height.data_type} if height else None,
            "height_is_z": float(np.abs(heights - points[:, 2]).max()) if len(heights) else 1e9,
            "evaluated_points": evaluated_points,
            "material_uses_height": uses_height and radius_ok,
            "camera": {"name": camera.name, "type": camera.data.type,
                       "background_image": camera.data.background_images[0].image.name
                       if camera.data.background_images else None},
            "scene_camera": scene.camera.name if scene.camera else None,
            "resolution": [scene.render.resolution_x, scene.render.resolution_y],
            "reprojection_error_px": error,
            "fit_bbox_iou": fit_bbox_iou,
            "footprint_iou": silhouette_iou(project(camera, footprint[::2]) / 1.0),
            "cloud_iou": silhouette_iou(project(camera, points)),
            "trained": trained,
            "plane_bounds": [*corners.min(axis=0).tolist(), *corners.max(axis=0).tolist()],
            "plane_uv_top_left": list(top_left),
        }
        if "mesh" in objects:
            mesh_eval = objects["mesh"].evaluated_get(depsgraph)
            info["mesh_polygons"] = len(mesh_eval.to_mesh().polygons)
            mesh_eval.to_mesh_clear()
        return info, points

    # A missing image: reported, nothing changes.
    before = snapshot()
    configure(image=str(work / "no_such_photo.png"))
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    report["missing_image"] = {"returned": returned, "raised": raised, "status": status(),
                               "unchanged": snapshot() == before}

    # A photo with no building and no mask: refused with the engine's line, nothing changes.
    configure(image=inputs["grass"], mask=None)
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    report["no_building"] = {"returned": returned, "raised": raised, "status": status(),
                             "unchanged": snapshot() == before}

    # Sampler Steps the bundled checkpoint cannot take: refused before anything runs, naming the field;
    # its menu offers the start alone and the one refinement step.
    configure()
    settings = bpy.context.scene.aim2pc
    settings.checkpoint, settings.steps = "", 20
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    report["unsupported_steps"] = {
        "returned": returned, "raised": raised, "status": status(), "unchanged": snapshot() == before,
        "menu": [item[:2] for item in addon.reconstruct.properties.step_items(settings, bpy.context)]}

    # An empty mask: the engine refuses it on the worker path; nothing changes.
    configure(mask=inputs["empty"])
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    report["empty_mask"] = {"returned": returned, "raised": raised, "status": status(),
                            "unchanged": snapshot() == before}

    # Cancel from the progress callback after the first step.
    seen = []

    def cancel_after_first(job):
        seen.append(job.step)
        if job.step >= 1:
            jobs.cancel()

    jobs.listeners.append(cancel_after_first)
    configure()
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    jobs.listeners.remove(cancel_after_first)
    report["cancel_sync"] = {"result": returned, "raised": raised, "status": status(), "steps_seen": len(seen),
                             "unchanged": snapshot() == before}

    # A full reconstruction (with the mesh), synchronously as under --background.
    configure(make_mesh=True)
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    assert raised is None, raised
    info, pixel_points = describe(bpy.data.collections["house"], 1.0)
    used, shown = used_mask(bpy.data.collections["house"])
    report["built"] = {"result": returned, "status": status(), **info,
                       "mask_plane": {**shown, "iou_with_input": iou(used, mask)}}


    # True size: 0.5 m per pixel.
    configure(gsd=0.5)
    # As a button press does, ask for the undo push (scripts' operator calls skip it by default).
    returned, raised = call(lambda: bpy.ops.aim2pc.reconstruct("EXEC_DEFAULT", True))
    assert raised is None, raised
    info, metric_points = describe(bpy.data.collections["house.001"], 0.5)
    info["scale_to_pixels"] = float(np.median(metric_points[:, 0] / np.where(pixel_points[:, 0] == 0, 1,
                                                                               pixel_points[:, 0])))
    report["metric"] = info

    # The synchronous run was one undo step: undo removes its collection, redo brings it back.
    def undo_check(name):
        removed = restored = False
        try:
            bpy.ops.ed.undo()
            removed = name not in bpy.data.collections
            bpy.ops.ed.redo()
            restored = name in bpy.data.collections
        except RuntimeError as error:
            return {"error": str(error)}
        return {"removed": removed, "restored": restored}

    report["metric"]["undo"] = undo_check("house.001")

    # The background-thread path, with the timer's poll driven by hand (no event loop here).
    bpy.ops.ed.undo_push(message="before the threaded run")
    jobs.FORCE_ASYNC = True
    configure()
    threads = []
    jobs.listeners.append(lambda job: threads.append(threading.get_ident()))
    before = snapshot()
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    job = jobs.current()
    threaded = {"returned": returned, "raised": raised, "busy_after_start": jobs.busy(),
                "timer_registered": bpy.app.timers.is_registered(jobs.poll),
                "unchanged_while_running": snapshot() == before,
                "worker_thread": job.thread.ident if job and job.thread else None, "main_thread": main_thread}
    threaded["second_job_refused"] = call(bpy.ops.aim2pc.reconstruct)[1] is not None
    deadline = time.monotonic() + 300
    while jobs.busy() and time.monotonic() < deadline:
        jobs.poll()
        time.sleep(0.02)
    jobs.listeners.clear()
    threaded["listener_threads"] = sorted(set(threads))
    threaded["status"] = status()
    threaded["collection"] = "house.002" if "house.002" in bpy.data.collections else None
    if threaded["collection"]:
        threaded["point_count"] = len(bpy.data.collections["house.002"].objects["house.002 cloud"].data.vertices)
    threaded["undo"] = undo_check("house.002")
    report["threaded"] = threaded

    before = snapshot()
    call(bpy.ops.aim2pc.reconstruct)
    deadline = time.monotonic() + 300
    while jobs.busy() and time.monotonic() < deadline:
        jobs.poll()
        job = jobs.current()
        if job is not None and job.step >= 1 and not job.cancelling:
            bpy.ops.aim2pc.cancel()
        time.sleep(0.02)
    report["threaded_cancel"] = {"status": status(), "unchanged": snapshot() == before}
    jobs.FORCE_ASYNC = False

    # No mask: the roof network finds the building of the bundled example photo, and the mask it used
    # is in the collection; given back as the panel's Mask Image, it is used as it is.
    example_truth = np.asarray(__import__("cv2").imread(inputs["example_mask"], 0) > 127)
    automatic = {}
    found_image = found_mask = None  # the automatic case's, which the passed_back case gives back
    for case in ("automatic", "passed_back", "outline"):
        configure(image=inputs["example"] if case != "outline" else inputs["image"], mask=None)
        settings = bpy.context.scene.aim2pc
        if case == "passed_back":
            settings.mask_image = found_image
        if case == "outline":  # an L drawn over the synthetic photo's plane, in its pixels (x = column, y = -row)
            outline = bpy.data.meshes.new("drawn outline")
            outline.from_pydata([(30, -25, 0.5), (90, -25, 0.5), (90, -60, 0.5), (135, -60, 0.5), (135, -95, 0.5),
                                 (30, -95, 0.5)], [], [(0, 1, 2, 3, 4, 5)])
            drawn = bpy.data.objects.new("drawn outline", outline)
            bpy.context.scene.collection.objects.link(drawn)
            settings.mask_object = drawn
        names = set(bpy.data.collections.keys())
        returned, raised = call(bpy.ops.aim2pc.reconstruct)
        made = [bpy.data.collections[n] for n in set(bpy.data.collections.keys()) - names]
        row = {"result": returned, "raised": raised, "collections": len(made)}
        if made:
            used, shown = used_mask(made[0])
            row.update(shown, iou_with_truth=iou(used, mask if case == "outline" else example_truth))
            if case == "automatic":
                plane = made[0].objects[f"{made[0].name} mask"]
                found_image = next(n for n in plane.data.materials[0].node_tree.nodes
                                   if n.bl_idname == "ShaderNodeTexImage").image
                found_mask = used
            if case == "passed_back":
                row["iou_with_passed_mask"] = iou(used, found_mask)
        settings.mask_image, settings.mask_object = None, None
        automatic[case] = row
    report["automatic"] = automatic

    # At true size with the sun's elevation and the Height Correction "learned" (its default is "none"): a
    # generated house's heights are read from its shadow and moved by the shipped pipeline's height correction,
    # which the installed extension holds.
    truth = json.loads((REPO / "tests" / "data" / "shadow_block" / "truth.json").read_text())
    configure(image=inputs["shadow_house"], mask=inputs["shadow_house_mask"], gsd=truth["syn44_000000"]["gsd_m"])
    settings = bpy.context.scene.aim2pc
    settings.sun_elevation, settings.height_correction = 35.0, "learned"
    names = set(bpy.data.collections.keys())
    returned, raised = call(bpy.ops.aim2pc.reconstruct)
    settings.sun_elevation, settings.height_correction = 0.0, "none"
    made = [bpy.data.collections[n] for n in set(bpy.data.collections.keys()) - names]
    cloud = next((o for c in made for o in c.objects if o.name.endswith(" cloud")), None)
    report["sun_heights"] = {"result": returned, "raised": raised, "status": status(),
                             "source": cloud.get("aim2pc_height_source") if cloud else None,
                             "cues": cloud.get("aim2pc_height_cues") if cloud else None}

    # Import City Block with a Sun Elevation and the Height Correction "learned" from the installed extension:
    # the block's azimuth is solved from its shadows and its buildings' heights read from the image, corrected
    # by the shipped pipeline.
    block_scene = bpy.data.scenes.new("Sunny block")
    with bpy.context.temp_override(scene=block_scene):
        returned, raised = call(lambda: bpy.ops.aim2pc.import_block(
            "EXEC_DEFAULT", True, image=inputs["shadow_block"], footprints=inputs["shadow_footprints"], points=200,
            sun_elevation=35.0, height_correction="learned", directory=str(work / "sunny_block")))
    manifest_path = work / "sunny_block" / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    report["block_sun_heights"] = {"result": returned, "raised": raised, "status": status(),
                                   "sun": manifest.get("sun"),
                                   "sources": [b["height_source"] for b in manifest.get("buildings", [])],
                                   "cues": [b["height_cues"] for b in manifest.get("buildings", [])]}

    # Dependencies: the installer runs Blender's Python's pip into the extension's user folder.
    prefs = bpy.context.preferences.addons[MODULE].preferences
    target = deps.user_site_packages(create=True)
    deps_report = {"missing_with_torch_present": deps.missing(), "python": sys.executable, "target": target,
                   "command": deps.install_command(target)}
    os.makedirs(os.path.join(target, "numpy"), exist_ok=True)  # a numpy pip might pull in: must not shadow
    saved = dict(deps.REQUIREMENTS)
    deps.REQUIREMENTS.clear()
    deps.REQUIREMENTS["aim2pc_probe"] = "aim2pc_probe==1.0"
    deps_report["missing_message"] = deps.problem()
    # Online access off (the bpy module's own setting, read-only) and no offline mirror: the real operator
    # refuses with one line and runs no pip; the same check with access on lets it run.
    deps_report["online_access"] = bpy.app.online_access
    deps_report["refusal"] = call(bpy.ops.aim2pc.install_dependencies) + (status(),)
    deps_report["refusal_when_online"] = deps.install_refusal(True)
    deps.PIP_EXTRA_ARGS[:] = ["--no-index", "--find-links", inputs["wheels"]]
    returned, raised = call(bpy.ops.aim2pc.install_dependencies)
    deps_report.update(install_result=returned, install_raised=raised, install_status=status())
    if returned == ["FINISHED"]:
        probe = importlib.import_module("aim2pc_probe")
        deps_report.update(probe_value=probe.VALUE, probe_file=probe.__file__)
    deps_report["shadowing_numpy_removed"] = not os.path.exists(os.path.join(target, "numpy"))
    deps_report["numpy_is_blenders"] = not np.__file__.startswith(target)
    deps.REQUIREMENTS.clear()
    deps.REQUIREMENTS.update(saved)
    deps.PIP_EXTRA_ARGS.clear()
    environment = str(work / "environment_site_packages")
    os.makedirs(environment, exist_ok=True)
    prefs.python_path = environment
    deps_report["python_path_added"] = os.path.normpath(environment) in sys.path
    report["deps"] = deps_report

    # A build that fails midway (Blender cannot read the photo) removes what it had made.
    from types import SimpleNamespace

    unreadable = work / "unreadable.png"
    unreadable.write_text("not a picture")
    fake = SimpleNamespace(points=np.random.default_rng(0).random((100, 3)) * 50, image_size=(WIDTH, HEIGHT),
                           units_per_pixel=1.0, centroid=np.zeros(3), radius=1.0, fitted_camera=None, settings={})
    before = snapshot()
    try:
        addon.reconstruct.scene.build(bpy.context.scene, fake, str(unreadable))
        raised = None
    except Exception as error:  # noqa: BLE001
        raised = str(error)
    report["build_failure"] = {"raised": raised, "unchanged": snapshot() == before}

    # Training data: a modelled hip-roof house, exported in the RoofGraphDataset layout.
    verts = [(2, 1, 0), (10, 1, 0), (10, 6, 0), (2, 6, 0), (2, 1, 3), (10, 1, 3), (10, 6, 3), (2, 6, 3),
             (4.5, 3.5, 5), (7.5, 3.5, 5)]
    faces = [(3, 2, 1, 0), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 9, 8), (6, 7, 8, 9),
             (5, 6, 9), (7, 4, 8)]
    mesh = bpy.data.meshes.new("Modelled House")
    mesh.from_pydata(verts, [], faces)
    house = bpy.data.objects.new("Modelled House", mesh)
    bpy.context.scene.collection.objects.link(house)
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == house)
    settings = bpy.context.scene.aim2pc
    settings.export_folder, settings.export_gsd, settings.export_samples = str(work / "export"), 0.05, 2
    settings.export_points = 2000
    before = snapshot()
    returned, raised = call(bpy.ops.aim2pc.export_dataset)
    report["export"] = {"returned": returned, "raised": raised, "status": status(), "unchanged": snapshot() == before,
                        "folder": str(work / "export"),
                        "files": sorted(str(p.relative_to(work / "export")) for p in (work / "export").rglob("*")
                                        if p.is_file())}

    # Unregister: nothing of the add-on may stay behind.
    added = list(deps._added_paths)
    poll = jobs.poll
    handler_names = {h.__name__ for h in bpy.app.handlers.load_pre}
    bpy.ops.preferences.addon_disable(module=MODULE)
    report["unregistered"] = {
        "disabled": MODULE not in bpy.context.preferences.addons,
        "classes": [name for name in dir(bpy.types) if name.startswith("AIM2PC")]
        + [op for op in dir(bpy.ops.aim2pc) if not op.startswith("_")],
        "scene_property": hasattr(bpy.types.Scene, "aim2pc"),
        "timer": bpy.app.timers.is_registered(poll),
        "handlers": [h.__name__ for h in bpy.app.handlers.load_pre if h.__name__ == "_cancel_on_load"],
        "handler_was_there": "_cancel_on_load" in handler_names,
        "added_paths": [path for path in added if path in sys.path],
        "had_paths": added,
    }
    Path(args.report).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(driver(sys.argv[1:]))
