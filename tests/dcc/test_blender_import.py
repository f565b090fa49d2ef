"""Issue 4 item 6: a real DCC reads our USD. Blender (bpy 4.5 LTS from PyPI, in its own venv
.venv-blender because it pins numpy<2) imports asset.usda and a bake's shot.usda headless with
its own USD importer; the depsgraph-evaluated meshes must equal what we wrote:

- the garment at several frames = the baked `points` samples (and the asset's static points);
- the skinned body = UsdSkel's own skinning (UsdSkel.Cache / SkinningQuery.ComputeSkinnedPoints)
  of the same composed stage, at the same time codes;
- the same bake written as value clips (`clip_frames`) reads in Blender exactly as the single
  cache file does. The shot also carries time-sampled splats, which Blender's USD 25.02 does
  not import (no ParticleField3DGaussianSplat type) and which must not disturb the import.

Conventions checked on the way (docs/dcc.md): Blender frame f = USD time code f (no offset, no
fps scaling); the importer converts Y-up to Z-up by giving the root prim's object a +90 degree
rotation about X, so Blender world (x, y, z) = USD (x, -z, y); vertex order and triangles are
kept (the importer neither splits nor reorders vertices of our meshes).
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors, random_splats, world_from_local

REPO = Path(__file__).resolve().parents[2]
BLENDER_VENV = Path(os.environ.get("AVATARBAKE_BLENDER_VENV", REPO / ".venv-blender"))
BLENDER_PYTHON = BLENDER_VENV / "bin" / "python"
SCRIPT = Path(__file__).resolve().parent / "blender_import.py"

TOLERANCE = 1e-5  # metres
ASSET_FRAMES = 10  # body animation of the asset: time codes 0..9
SHOT_START, SHOT_FRAMES = 1001, 8  # the bake: time codes 1001..1008
ASSET_CHECK_FRAMES = [0, 3, 6.5, 9]
SHOT_CHECK_FRAMES = [1001, 1002, 1004.5, 1005, 1007, 1008]
SHOT_CLIP_FRAMES = 3  # the value-clipped variant of the shot: seams at 1004 and 1007
GARMENT_PRIM, BODY_PRIM, SKELETON_PRIM = str(layout.GARMENT), str(layout.BODY_MESH), str(layout.SKELETON)

# USD (Y up) from Blender world (Z up): the importer's root rotation is +90 deg about X,
# blender = Z_UP_FROM_Y_UP @ usd, so usd = Z_UP_FROM_Y_UP.T @ blender.
Z_UP_FROM_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def axis_rotation(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rigid(rotation=np.eye(3), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, translation
    return matrix


# Bind-pose joint frames with rotations (the fixture's are axis-aligned), so Blender has to
# get its bone rest orientation/roll conversion right, not just the translations.
BIND_ROTATIONS = [((0.3, 1.0, 0.2), 0.4), ((1.0, 0.0, 0.5), -0.6), ((0.0, 0.4, 1.0), 0.9)]
# Per-joint pose rotation axes; the root also turns and walks.
POSE_AXES = [(0.0, 1.0, 0.0), (1.0, 0.2, 0.0), (0.3, 0.0, 1.0)]


def joint_motion(bind_local: np.ndarray, frames: int, amplitude: float, phase: float) -> np.ndarray:
    """(frames, J, 4, 4) local transforms: each joint rotates about its own axis off its
    bind-local frame; the root also translates (metres)."""
    local = np.repeat(bind_local[None], frames, axis=0)
    for frame in range(frames):
        s = np.sin(phase + 0.45 * frame)
        for joint, axis in enumerate(POSE_AXES):
            offset = (0.03 * frame, 0.01 * s, -0.02 * frame) if joint == 0 else (0.0, 0.0, 0.0)
            local[frame, joint] = bind_local[joint] @ rigid(axis_rotation(axis, amplitude * s * (joint + 1)), offset)
    return local


def garment_motion(rest: np.ndarray, frames: int) -> np.ndarray:
    """A non-rigid flutter: every vertex moves differently in x, y and z (centimetres)."""
    t = np.arange(frames, dtype=np.float64)[:, None]
    x, y, z = rest[:, 0][None], rest[:, 1][None], rest[:, 2][None]
    offset = np.stack(
        [0.03 * np.sin(6 * y + 0.7 * t), 0.01 * np.cos(5 * x - 0.5 * t) * t / frames, 0.04 * np.sin(4 * x + 3 * y + t)], axis=-1
    )
    return (rest[None] + offset).astype(np.float32)


@pytest.fixture(scope="module")
def dcc_files(tmp_path_factory, cylinder_rig, grid_garment):
    """asset.usda (+ body/garment/gaussians/physics layers) and bake/flutter/shot.usda."""
    folder = tmp_path_factory.mktemp("dcc")
    parents = cylinder_rig["parents"]
    bind = cylinder_rig["bind_transforms"].copy()
    for joint, (axis, angle) in enumerate(BIND_ROTATIONS):
        bind[joint, :3, :3] = axis_rotation(axis, angle)
    bind_local = bind.copy()
    for joint, parent in enumerate(parents):
        if parent >= 0:
            bind_local[joint] = np.linalg.inv(bind[parent]) @ bind[joint]
    assert np.allclose(world_from_local(bind_local, parents), bind)
    rig = dict(cylinder_rig, bind_transforms=bind, joint_local_transforms=joint_motion(bind_local, ASSET_FRAMES, 0.25, 0.0))

    body = usd_io.write_body_rig(folder / "body.usdc", fps=FPS, provenance=PROVENANCE, **rig)
    garment = usd_io.write_garment(folder / "garment.usdc", fps=FPS, provenance=PROVENANCE, **grid_garment)
    gaussians = usd_io.write_gaussians(
        folder / "gaussians.usdc", fps=FPS, provenance=PROVENANCE,
        body=random_splats(12, 1, seed=1, faces=len(cylinder_rig["faces"])),
        garment=random_splats(8, 0, seed=2, faces=len(grid_garment["faces"])),
    )
    physics = usd_io.write_physics_overlay(
        folder / "physics.usda", fps=FPS, provenance=PROVENANCE, physics={"youngsModulus": 3.5e5}, body_friction=0.4
    )
    asset = usd_io.write_asset(
        folder / "asset.usda", body_path=body, garment_path=garment, gaussians_path=gaussians, physics_path=physics,
        fps=FPS, provenance=PROVENANCE, frame_range=(0.0, ASSET_FRAMES - 1.0),
    )
    garment_points = garment_motion(grid_garment["rest_points"], SHOT_FRAMES)
    bake = dict(
        asset_path=asset, fps=FPS, garment_points=garment_points, splats=splat_motion({"body": 12, "garment": 8}),
        body_joint_local_transforms=joint_motion(bind_local, SHOT_FRAMES, 0.35, 1.0),
        start_time_code=float(SHOT_START), provenance=dict(PROVENANCE, motion="flutter"),
    )
    _, shot = usd_io.write_bake(folder / "bake" / "flutter", **bake)
    # The same bake as value clips (time codes 1001-1004, 1004-1007, 1007-1008).
    _, shot_clips = usd_io.write_bake(folder / "bake" / "flutter_clips", clip_frames=SHOT_CLIP_FRAMES, **bake)
    assert len(list((shot_clips.parent / usd_io.CLIP_FOLDER).glob("cache.*.usdc"))) == 3
    for path in (asset, shot, shot_clips):
        assert_no_validation_errors(path)
    return dict(asset=asset, shot=shot, shot_clips=shot_clips, garment_points=garment_points)


def splat_motion(counts: dict[str, int]) -> dict[str, usd_io.SplatFrames]:
    """Time-sampled splats (Blender does not import splats; they must not disturb the import)."""
    rng = np.random.default_rng(5)
    frames = {}
    for name, count in counts.items():
        base = rng.uniform(-0.3, 0.3, (count, 3))
        frames[name] = usd_io.SplatFrames(
            positions=np.stack([base + 0.01 * i for i in range(SHOT_FRAMES)]).astype(np.float32),
            orientations=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (SHOT_FRAMES, count, 1)),
            scales=np.full((SHOT_FRAMES, count, 3), 0.01, np.float32))
    return frames


def run_blender(usd_path: Path, out: Path, frames: list[float], plugin_path: bool, fps: float | None = None) -> dict:
    """Import usd_path in Blender, dump evaluated garment/body points at `frames` (scene fps
    set to `fps` after the import if given: the importer leaves it at Blender's 24)."""
    if not BLENDER_PYTHON.exists():
        pytest.skip(f"Blender venv absent: no {BLENDER_PYTHON} (create it with `python3.11 -m venv {BLENDER_VENV}` "
                    f"and `{BLENDER_VENV}/bin/pip install 'bpy==4.5.*'`)")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PXR_PLUGINPATH_NAME")}
    if plugin_path:  # how a DCC user makes GarmentPhysicsAPI known to the DCC's own USD
        env["PXR_PLUGINPATH_NAME"] = str(REPO / "schemas")
    command = [
        str(BLENDER_PYTHON), str(SCRIPT), "--usd", str(usd_path), "--out", str(out),
        "--frames", ",".join(map(str, frames)), "--prim", GARMENT_PRIM, "--prim", BODY_PRIM,
    ] + (["--fps", str(fps)] if fps is not None else [])
    completed = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300, cwd=out.parent)
    assert completed.returncode == 0, f"{' '.join(command)}\nstdout:\n{completed.stdout}\nstderr:\n{completed.stderr}"
    report = json.loads((out / "report.json").read_text())

    def dump(prim: str, suffix: str = "") -> Path:  # blender_import.py's file names
        return out / f"{prim.strip('/').replace('/', '_')}{suffix}.npy"

    prims = (GARMENT_PRIM, BODY_PRIM)
    report["points"] = {prim: np.load(dump(prim), allow_pickle=False) for prim in prims}
    report["faces"] = {prim: np.load(dump(prim, ".faces"), allow_pickle=False) for prim in prims}
    report["velocity"] = {
        prim: np.load(dump(prim, ".velocity"), allow_pickle=False) for prim in prims if dump(prim, ".velocity").exists()
    }
    return report


@pytest.fixture(scope="module")
def blender(dcc_files, tmp_path_factory):
    folder = tmp_path_factory.mktemp("blender")
    return {
        # x.5: a subframe (motion blur samples those), halfway between two time samples.
        # The asset runs as imported (scene fps 24, our layers say 25, no schema plugin); the
        # shot as a user would set it up (fps = timeCodesPerSecond, PXR_PLUGINPATH_NAME=schemas/).
        # Frame f = time code f either way.
        "asset": run_blender(dcc_files["asset"], folder / "asset", ASSET_CHECK_FRAMES, plugin_path=False),
        "shot": run_blender(dcc_files["shot"], folder / "shot", SHOT_CHECK_FRAMES, plugin_path=True, fps=FPS),
        "shot_clips": run_blender(dcc_files["shot_clips"], folder / "shot_clips", SHOT_CHECK_FRAMES, plugin_path=True, fps=FPS),
    }


def to_usd_space(blender_world: np.ndarray) -> np.ndarray:
    return blender_world @ Z_UP_FROM_Y_UP  # row vectors: (Z.T @ p).T = p.T @ Z


def usdskel_skinned_body(stage_path: Path, time_codes) -> np.ndarray:
    """World-space body points skinned by UsdSkel itself at each time code."""
    stage = Usd.Stage.Open(str(stage_path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(layout.BODY)), Usd.PrimDefaultPredicate)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(layout.SKELETON))
    skel_query = cache.GetSkelQuery(skeleton)
    mesh_prim = stage.GetPrimAtPath(BODY_PRIM)
    skinning_query = cache.GetSkinningQuery(mesh_prim)
    result = []
    for time_code in time_codes:
        time = Usd.TimeCode(float(time_code))
        points = UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get(time)
        assert skinning_query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time)
        # Skinned points are in skeleton space; the skeleton's world transform places them.
        skel_to_world = np.array(UsdGeom.Xformable(skeleton.GetPrim()).ComputeLocalToWorldTransform(time)).T
        p = np.asarray(points, np.float64)
        result.append(p @ skel_to_world[:3, :3].T + skel_to_world[:3, 3])
    return np.stack(result)


def composed_points(stage_path: Path, prim: str, time_codes, attribute: str = "points") -> np.ndarray:
    """What USD itself gives for the mesh's points (or velocities) at each time code
    (linear interpolation between samples at a subframe)."""
    stage = Usd.Stage.Open(str(stage_path))
    attribute = stage.GetPrimAtPath(prim).GetAttribute(attribute)
    return np.stack([np.asarray(attribute.Get(Usd.TimeCode(float(t))), np.float64) for t in time_codes])


@pytest.mark.parametrize("which", ["asset", "shot", "shot_clips"])
def test_blender_keeps_hierarchy_topology_axes_and_frame_range(blender, dcc_files, which):
    report = blender[which]
    objects = report["objects"]
    assert report["import_result"] == ["FINISHED"]
    assert objects[BODY_PRIM]["modifiers"] == ["ARMATURE"]
    assert objects[BODY_PRIM]["vertex_groups"] == ["root", "spine", "chest"]
    assert objects[SKELETON_PRIM]["type"] == "ARMATURE" and objects[SKELETON_PRIM]["action"]
    assert objects[SKELETON_PRIM]["bones"] == ["root", "spine", "chest"]
    # Y up -> Z up: a +90 deg X rotation on the root prim's object (float32 rounding: ~1e-7).
    assert np.allclose(np.array(objects["/" + layout.ROOT_NAME]["matrix_world"])[:3, :3], Z_UP_FROM_Y_UP, atol=1e-6)
    stage = Usd.Stage.Open(str(dcc_files[which]))
    assert (report["frame_start"], report["frame_end"]) == (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    garment, body = usd_io.read_garment(stage), usd_io.read_body(stage)
    # Same vertex count, order and triangles as authored: compare by index.
    np.testing.assert_array_equal(report["faces"][GARMENT_PRIM], garment.faces)
    np.testing.assert_array_equal(report["faces"][BODY_PRIM], body.faces)
    if which != "asset":  # time-sampled points come in through a Mesh Sequence Cache modifier
        assert objects[GARMENT_PRIM]["modifiers"] == ["MESH_SEQUENCE_CACHE"]


@pytest.mark.parametrize("which", ["shot", "shot_clips"])
def test_blender_garment_equals_baked_points(blender, dcc_files, which):
    report = blender[which]
    frames = np.array(report["frames"])
    expected = composed_points(dcc_files[which], GARMENT_PRIM, frames)
    whole = frames == np.round(frames)
    baked = dcc_files["garment_points"][frames[whole].astype(int) - SHOT_START].astype(np.float64)
    np.testing.assert_array_equal(expected[whole], baked)  # Blender frame f is compared with time code f
    seen = to_usd_space(report["points"][GARMENT_PRIM])
    error = np.abs(seen - expected).max(axis=(1, 2))
    assert error.max() <= TOLERANCE, f"garment: Blender vs baked points differ by {dict(zip(frames, error))} m"
    steps = np.abs(np.diff(dcc_files["garment_points"], axis=0)).max(axis=(1, 2))
    assert steps.min() > 100 * TOLERANCE  # an off-by-one frame mapping would fail


@pytest.mark.parametrize("which", ["shot", "shot_clips"])
def test_blender_garment_velocities_equal_baked(blender, dcc_files, which):
    """The baked velocities (m/s) reach Blender's 'velocity' attribute (motion blur) unscaled."""
    report = blender[which]
    assert GARMENT_PRIM in report["velocity"], "Blender did not import the garment's velocities"
    expected = composed_points(dcc_files[which], GARMENT_PRIM, report["frames"], attribute="velocities")
    error = np.abs(to_usd_space(report["velocity"][GARMENT_PRIM]) - expected).max()
    assert error <= TOLERANCE, f"garment velocities: Blender vs baked differ by {error:.3g} m/s"


def test_blender_static_garment_of_asset(blender, dcc_files):
    report = blender["asset"]
    expected = composed_points(dcc_files["asset"], GARMENT_PRIM, report["frames"])
    error = np.abs(to_usd_space(report["points"][GARMENT_PRIM]) - expected).max()
    assert error <= TOLERANCE, f"garment (asset): Blender vs USD points differ by {error:.3g} m"


@pytest.mark.parametrize("which", ["asset", "shot", "shot_clips"])
def test_blender_skinned_body_equals_usdskel(blender, dcc_files, which):
    report = blender[which]
    expected = usdskel_skinned_body(dcc_files[which], report["frames"])
    seen = to_usd_space(report["points"][BODY_PRIM])
    error = np.abs(seen - expected).max()
    assert error <= TOLERANCE, f"body ({which}): Blender armature vs UsdSkel skinning differ by {error:.3g} m"
    rest = usd_io.read_body(dcc_files[which]).rest_vertices
    assert np.abs(expected - rest[None]).max() > 0.05  # the pose is far from the bind pose


def test_blender_reads_value_clips_like_the_single_file(blender):
    """Blender's own USD resolves the clipped shot to exactly what it reads from the single
    cache file, garment and skinned body, at every checked frame (seams and a subframe too)."""
    single, clipped = blender["shot"], blender["shot_clips"]
    assert clipped["frames"] == single["frames"]
    assert (clipped["frame_start"], clipped["frame_end"]) == (single["frame_start"], single["frame_end"])
    for prim in (GARMENT_PRIM, BODY_PRIM):
        np.testing.assert_array_equal(clipped["points"][prim], single["points"][prim])
    np.testing.assert_array_equal(clipped["velocity"][GARMENT_PRIM], single["velocity"][GARMENT_PRIM])


def test_blender_import_keeps_fps_range_splats_and_physics(dcc_files, tmp_path):
    """`avatarbake blender-import`: the .blend plays at the stage's fps over its range, holds a
    point cloud per splat prim with its attributes, and the physics as garment properties."""
    import sys

    if not BLENDER_PYTHON.exists():
        pytest.skip(f"Blender venv absent: no {BLENDER_PYTHON}")
    shot, blend = dcc_files["shot"], tmp_path / "shot.blend"
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    made = subprocess.run([sys.executable, "-m", "pipeline.cli", "blender-import", str(shot), "--blend", str(blend),
                           "--blender-python", str(BLENDER_PYTHON)], capture_output=True, text=True, timeout=300,
                          env=env, cwd=REPO)
    assert made.returncode == 0, made.stdout + made.stderr
    frames = [1001, 1002, 1004, 1006, 1008]
    dump = tmp_path / "dump"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PXR_PLUGINPATH_NAME")}
    read = subprocess.run([str(BLENDER_PYTHON), str(SCRIPT.parent / "blend_dump.py"), "--blend", str(blend),
                           "--out", str(dump), "--frames", ",".join(map(str, frames))],
                          capture_output=True, text=True, timeout=300, env=clean)
    assert read.returncode == 0, read.stdout + read.stderr
    report = json.loads((dump / "report.json").read_text())
    assert report["fps"] == pytest.approx(FPS)
    assert (report["frame_start"], report["frame_end"]) == (SHOT_START, SHOT_START + SHOT_FRAMES - 1)
    garment = np.load(dump / "garment.npy") @ Z_UP_FROM_Y_UP          # Blender world -> USD
    expected = dcc_files["garment_points"][[f - SHOT_START for f in frames]]
    np.testing.assert_allclose(garment, expected, atol=TOLERANCE)
    splats = usd_io.read_gaussians(shot, Usd.TimeCode(SHOT_START))
    for part, name in (("body", "BodySplats"), ("garment", "GarmentSplats")):
        cloud = report["clouds"][name]
        assert cloud["points"] == len(splats[part].positions) and cloud["parent"] == "Gaussians"
        assert {"position", "scale", "rotation", "opacity", "color"} <= set(cloud["attributes"])
        np.testing.assert_allclose(np.load(dump / f"{name}.position.npy"), splats[part].positions, atol=1e-6)
        np.testing.assert_allclose(np.load(dump / f"{name}.scale.npy"), splats[part].scales, rtol=1e-6)
        np.testing.assert_allclose(np.load(dump / f"{name}.opacity.npy"), splats[part].opacities, atol=1e-6)
        np.testing.assert_allclose(np.abs(np.sum(np.load(dump / f"{name}.rotation.npy") * splats[part].orientations, 1)),
                                   1.0, atol=1e-5)     # the same unit quaternion (w, x, y, z), up to sign
    physics = usd_io.read_garment_physics(shot)
    assert report["garment_properties"] == pytest.approx({f"garmentPhysics:{k}": v for k, v in physics.items()})
