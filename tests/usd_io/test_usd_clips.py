"""Issue 4: value clips for long shots. The same motion baked into one cache.usdc and into
value clips must resolve, through Usd.Stage, the same value for every attribute at every
time code (whole frames, subframes between samples and seams, and outside the shot), and
every clip layer must pass validation on its own."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors
from test_usd_bake import FRAMES, START, garment_motion, splat_motion, walk_motion

END = START + FRAMES - 1
# Whole frames, quarter frames (subframes inside a clip and across every seam), and beyond
# both ends of the shot (held values).
PROBE_TIMES = np.arange(START - 2, END + 2.01, 0.25)


def bake(folder, built_asset, grid_garment, cylinder_rig, clip_frames, **extra):
    kwargs = dict(splats={"garment": splat_motion(20), "body": splat_motion(30)},
                  body_joint_local_transforms=walk_motion(cylinder_rig))
    kwargs.update(extra)
    return usd_io.write_bake(folder, asset_path=built_asset["asset"], fps=FPS,
                             garment_points=garment_motion(grid_garment["rest_points"]), start_time_code=START,
                             provenance=dict(PROVENANCE, motion="walk"), clip_frames=clip_frames, **kwargs)


@pytest.fixture(scope="module")
def single(built_asset, grid_garment, cylinder_rig):
    return bake(built_asset["folder"] / "bake" / "single", built_asset, grid_garment, cylinder_rig, 0)


def sampled_specs(layer_path) -> int:
    """Attribute specs holding time samples in one layer (no composition)."""
    layer = Sdf.Layer.FindOrOpen(str(layer_path))
    return len(usd_io.clips.sampled_attribute_paths(layer))


def assert_same_resolved_values(path_a, path_b) -> int:
    """Every attribute of every prim of two composed stages: same time samples and the same
    value at every PROBE_TIMES time and at the default time. Returns the values compared."""
    a, b = Usd.Stage.Open(str(path_a)), Usd.Stage.Open(str(path_b))
    prims_a = [p.GetPath() for p in a.Traverse()]
    assert prims_a == [p.GetPath() for p in b.Traverse()]
    compared = 0
    for path in prims_a:
        attributes_a = {x.GetName(): x for x in a.GetPrimAtPath(path).GetAttributes()}
        attributes_b = {x.GetName(): x for x in b.GetPrimAtPath(path).GetAttributes()}
        assert sorted(attributes_a) == sorted(attributes_b), path
        for name, attribute in attributes_a.items():
            other = attributes_b[name]
            assert attribute.GetTimeSamples() == other.GetTimeSamples(), attribute.GetPath()
            assert attribute.Get() == other.Get(), attribute.GetPath()
            if attribute.GetNumTimeSamples() == 0:
                continue
            for time in PROBE_TIMES:
                assert attribute.Get(time) == other.Get(time), f"{attribute.GetPath()} at {time}"
                compared += 1
    return compared


@pytest.mark.parametrize("clip_frames", [1, 4, 5])
def test_clipped_bake_resolves_like_the_single_file(single, built_asset, grid_garment, cylinder_rig, clip_frames):
    cache, shot = bake(built_asset["folder"] / "bake" / f"clips{clip_frames}", built_asset, grid_garment, cylinder_rig, clip_frames)
    clip_count = -(-(FRAMES - 1) // clip_frames)
    folder = cache.parent / usd_io.CLIP_FOLDER
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [usd_io.clip_file_name(i) for i in range(clip_count)] + [usd_io.MANIFEST_NAME])
    # The samples really live in the clips: none left in the anchor, every one in some clip.
    assert sampled_specs(cache) == 0
    assert sampled_specs(single[0]) > 0
    for i in range(clip_count):
        assert sampled_specs(folder / usd_io.clip_file_name(i)) == sampled_specs(single[0])
    stage = Usd.Stage.Open(str(shot))
    points = UsdGeom.Mesh(stage.GetPrimAtPath(layout.GARMENT)).GetPointsAttr()
    assert points.GetResolveInfo(START + 1).GetSource() == Usd.ResolveInfoSourceValueClips

    compared = assert_same_resolved_values(single[1], shot)
    assert compared > 10 * len(PROBE_TIMES)  # garment, splats, skeleton animation, extents


def test_clip_metadata_is_what_usdclipsapi_reads(built_asset, grid_garment, cylinder_rig):
    cache, shot = bake(built_asset["folder"] / "bake" / "meta", built_asset, grid_garment, cylinder_rig, 4)
    stage = Usd.Stage.Open(str(shot))
    clips = Usd.ClipsAPI(stage.GetPrimAtPath(layout.ROOT))
    paths = [p.path for p in clips.GetClipAssetPaths()]
    assert paths == [f"./clips/{usd_io.clip_file_name(i)}" for i in range(3)]  # relative: the folder can move
    assert [p.resolvedPath for p in clips.ComputeClipAssetPaths()] == [str(cache.parent / p[2:]) for p in paths]
    assert clips.GetClipPrimPath() == str(layout.ROOT)
    assert [tuple(a) for a in clips.GetClipActive()] == [(START, 0.0), (START + 4, 1.0), (START + 8, 2.0)]
    assert [tuple(t) for t in clips.GetClipTimes()] == [(START, START), (END, END)]
    assert clips.GetClipManifestAssetPath().path == f"./clips/{usd_io.MANIFEST_NAME}"
    # Consecutive clips share their seam frame; each clip layer's start/end is its own range.
    for i, (first, last) in enumerate(usd_io.clip_ranges(FRAMES, 4)):
        layer = Sdf.Layer.FindOrOpen(str(cache.parent / paths[i]))
        assert (layer.startTimeCode, layer.endTimeCode) == (START + first, START + last)
        assert layer.ListTimeSamplesForPath(layout.GARMENT.AppendProperty("points")) == list(START + np.arange(first, last + 1.0))
    assert usd_io.clip_ranges(FRAMES, 4) == [(0, 4), (4, 8), (8, 11)]


def test_clip_layers_validate(built_asset, grid_garment, cylinder_rig):
    cache, shot = bake(built_asset["folder"] / "bake" / "valid", built_asset, grid_garment, cylinder_rig, 5)
    folder = cache.parent / usd_io.CLIP_FOLDER
    layers = sorted(folder.glob("cache.*.usdc"))
    assert len(layers) == 3
    for layer in layers + [folder / usd_io.MANIFEST_NAME, cache]:
        assert_no_validation_errors(layer)
    assert_no_validation_errors(shot, shot_range=(START, END))


def test_clipped_bake_of_a_mesh_sequence_body(built_asset, grid_garment, cylinder_rig, tmp_path):
    """Body points (no rig) go into the clips too."""
    rest = cylinder_rig["rest_vertices"]
    body = usd_io.write_body_mesh_sequence(tmp_path / "body.usdc", vertices=np.stack([rest, rest + 0.01]), faces=cylinder_rig["faces"], fps=FPS)
    garment = usd_io.write_garment(tmp_path / "garment.usdc", fps=FPS, **grid_garment)
    asset = usd_io.write_asset(tmp_path / "asset.usda", body_path=body, garment_path=garment, fps=FPS)
    motion = np.stack([rest + [0.0, 0.01 * np.sin(i), 0.02 * i] for i in range(FRAMES)]).astype(np.float32)
    shots = []
    for clip_frames in (0, 3):
        _, shot = bake(tmp_path / "bake" / str(clip_frames), dict(asset=asset), grid_garment, cylinder_rig, clip_frames,
                       splats=None, body_joint_local_transforms=None, body_vertices=motion)
        assert_no_validation_errors(shot)
        shots.append(shot)
    assert_same_resolved_values(*shots)
    np.testing.assert_array_equal(usd_io.read_body(shots[1]).vertices, motion)


def test_rebake_replaces_clips(built_asset, grid_garment, cylinder_rig, single):
    folder = built_asset["folder"] / "bake" / "rebake"
    bake(folder, built_asset, grid_garment, cylinder_rig, 2)
    assert len(list((folder / usd_io.CLIP_FOLDER).glob("cache.*.usdc"))) == 6
    bake(folder, built_asset, grid_garment, cylinder_rig, 6)
    assert sorted(p.name for p in (folder / usd_io.CLIP_FOLDER).iterdir()) == [
        usd_io.clip_file_name(0), usd_io.clip_file_name(1), usd_io.MANIFEST_NAME]
    _, shot = bake(folder, built_asset, grid_garment, cylinder_rig, 0)  # one file: no clips left behind
    assert not (folder / usd_io.CLIP_FOLDER).exists()
    assert_same_resolved_values(single[1], shot)


def test_a_shot_not_longer_than_clip_frames_is_one_file(built_asset, grid_garment, cylinder_rig):
    cache, _ = bake(built_asset["folder"] / "bake" / "short", built_asset, grid_garment, cylinder_rig, FRAMES)
    assert not (cache.parent / usd_io.CLIP_FOLDER).exists()
    assert sampled_specs(cache) > 0


def test_bad_clip_frames_is_refused(built_asset, grid_garment, cylinder_rig, tmp_path):
    with pytest.raises(usd_io.UsdInputError, match="clip_frames"):
        bake(tmp_path / "bad", built_asset, grid_garment, cylinder_rig, -1)
    assert not (tmp_path / "bad").exists()


def test_bake_stage_clip_policy():
    """clip_frames = 0 is automatic: one file up to the threshold, clips beyond it."""
    from stages.bake import AUTO_CLIP_FRAMES, AUTO_CLIP_THRESHOLD, BakeParams, effective_clip_frames

    assert BakeParams().clip_frames == 0
    assert effective_clip_frames(AUTO_CLIP_THRESHOLD, 0) == 0
    assert effective_clip_frames(AUTO_CLIP_THRESHOLD + 1, 0) == AUTO_CLIP_FRAMES
    assert effective_clip_frames(300, 100) == 100
    assert effective_clip_frames(300, 300) == 0
