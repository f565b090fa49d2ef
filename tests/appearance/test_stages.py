"""The three appearance stages through the real CLI on a tiny written capture."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from appearance_scenes import HERE, combined

PROJECT = """\
[project]
name = "apptest"

[capture]
path = "capture"

[[motion]]
name = "test"
source = "capture:test"

[fit_appearance]
iterations = 30
frame_step = 1
body_faces = 500
ao_rays = 8

[render]
exr = true
"""


@pytest.fixture(scope="module")
def project(tmp_path_factory, tiny_scene):
    from solver.gaussians.synthetic import ground_truth_images
    from stages.capture import write_capture

    scene, cameras = tiny_scene
    n = scene.num_frames
    verts, faces = combined(scene, slice(0, n))
    images, masks = ground_truth_images(verts, faces, cameras, ao_rays=8)
    root = tmp_path_factory.mktemp("app")
    write_capture(root / "capture", fps=scene.fps, cameras=cameras, clips=scene.clips,
                  garment_frames=scene.kinematic_garment_frames(), garment_faces=scene.garment.faces,
                  garment_uv=scene.garment.uv, attachment=scene.garment.attachment,
                  images={c.name: list(images[i]) for i, c in enumerate(cameras)},
                  masks={c.name: list(masks[i]) for i, c in enumerate(cameras)},
                  body_rig=scene.rig(), body_frames=scene.body_frames,
                  generator={"tool": "tests/appearance", "seed": 0})
    (root / "avatarbake.toml").write_text(PROJECT)
    env = dict(os.environ, AVATARBAKE_STAGES="stages.ingest,stages.fit_appearance,fake_simulate,stages.render,stages.eval_appearance",
               PYTHONPATH=os.pathsep.join([str(HERE)] + sys.path))
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(root / "avatarbake.toml"), "build"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return root / "out", scene, cameras


def test_fit_appearance_outputs(project):
    import usd_io

    out, scene, _ = project
    fit = out / "fit_appearance"
    report = json.loads((fit / "train.json").read_text())
    assert report["model"]["gaussians"] == report["gaussians"] > 0
    assert report["no_shadow"]["shadow"] is False
    assert len(report["model"]["loss"]) == 30 and report["model"]["loss"][-1] < report["model"]["loss"][0]
    splats = usd_io.read_gaussians(fit / "gaussians.usdc")
    got = {k: v.count for k, v in (splats.items() if isinstance(splats, dict) else vars(splats).items()) if v is not None}
    assert got["body"] == report["model"]["gaussians_body"] and got["garment"] == report["model"]["gaussians_garment"]
    # one .ply per splat prim, each the same splats as its USD prim
    for part in ("body", "garment"):
        ply = usd_io.read_gaussians_ply(fit / f"gaussians_{part}.ply")
        assert ply.count == report["model"][f"gaussians_{part}"]
        np.testing.assert_allclose(ply.positions, getattr(splats, part).positions if not isinstance(splats, dict)
                                   else splats[part].positions, rtol=0, atol=1e-6)
    assert not (fit / "gaussians.ply").exists()
    with np.load(fit / "appearance.npz") as a:
        assert "shadow_W1" in a.files and "noshadow_g_face_ids" in a.files
        assert not bool(a["noshadow_has_shadow"])


def test_render_outputs(project):
    import cv2

    out, scene, cameras = project
    r = out / "render" / "test"
    report = json.loads((r / "render.json").read_text())
    clip = next(c for c in scene.clips if c.name == "test")
    assert report["frames"] == list(range(clip.start, clip.end + 1))
    assert report["cameras"] == [c.name for c in cameras] + ["turntable"]
    for cam in report["cameras"]:
        for f in report["frames"]:
            img = cv2.imread(str(r / "frames" / cam / f"{f:05d}.png"), cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint8 and img.shape == (64, 48, 4)
            assert img[..., 3].max() == 255 and img[..., 3].min() == 0
            assert (r / "exr" / cam / f"{f:05d}.exr").exists()
            if cam != "turntable":
                assert (r / "no_shadow" / cam / f"{f:05d}.png").exists()
    cap = cv2.VideoCapture(str(r / "preview.mp4"))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == len(report["frames"])


def test_eval_appearance(project):
    out, _, cameras = project
    ev = json.loads((out / "eval_appearance" / "eval_appearance.json").read_text())
    assert ev["cameras"] == len(cameras) and ev["frames"] == 2
    for key in ("psnr", "ssim", "psnr_no_shadow", "ssim_no_shadow"):
        assert np.isfinite(ev[key])
    assert ev["psnr"] > 15.0 and 0.0 < ev["ssim"] <= 1.0


def test_exr_matches_png(project):
    from stages.render import read_exr, read_rgba_premultiplied

    out, _, _ = project
    r = out / "render" / "test"
    f = json.loads((r / "render.json").read_text())["frames"][0]
    exr, names = read_exr(r / "exr" / "cam00" / f"{f:05d}.exr")
    assert names == ["A", "B", "G", "R"] and exr.dtype == np.float32
    rgb, alpha = read_rgba_premultiplied(r / "frames" / "cam00" / f"{f:05d}.png")
    np.testing.assert_allclose(exr[..., 0], alpha, atol=1 / 255)
    np.testing.assert_allclose(exr[..., [3, 2, 1]], rgb, atol=2 / 255)


def test_exr_reads_in_openexr(tmp_path):
    """The EXR writer against the reference library (OpenEXR, in the [test] extra)."""
    import OpenEXR
    from stages.render import write_exr

    rgba = np.random.default_rng(0).random((5, 7, 4)).astype(np.float32)
    write_exr(tmp_path / "t.exr", rgba)
    with OpenEXR.File(str(tmp_path / "t.exr")) as f:
        np.testing.assert_array_equal(f.channels()["RGBA"].pixels, rgba)
