"""Blender Cycles renders of the synthetic capture (bpy in its own venv, run as a subprocess)."""

from __future__ import annotations

import numpy as np
import pytest

from stages.capture import blender_render as br
from synth_scenes import look_at_camera, ring_cameras, skirt_on_sphere, uv_sphere

needs_blender = pytest.mark.skipif(
    not br.blender_python().exists(),
    reason=f"Blender venv missing ({br.blender_python()}); {br.INSTALL_HINT}",
)


# --- no Blender needed ------------------------------------------------------------------------


def test_camera_conversion_rejects_non_square_pixels():
    with pytest.raises(ValueError, match="fx != fy"):
        br.opencv_to_blender_camera([[100, 0, 10], [0, 90, 10], [0, 0, 1]], np.eye(3), np.zeros(3), 20, 20)


def test_camera_conversion_axes_and_centre():
    cam = look_at_camera("c", [0.3, 1.2, 2.0], [0.0, 1.0, 0.0], 100.0, 64, 48, cx=20.0, cy=30.0)
    conv = br.opencv_to_blender_camera(cam["K"], cam["R"], cam["t"], 64, 48)
    M = conv["matrix_world"]
    R = np.asarray(cam["R"])
    np.testing.assert_allclose(M[:3, 3], [0.3, 1.2, 2.0], atol=1e-12)
    # Blender camera looks down its -Z: that is OpenCV's +z (third row of R)
    np.testing.assert_allclose(-M[:3, 2], R[2], atol=1e-12)
    # Blender +Y (up in the image) is OpenCV -y (down)
    np.testing.assert_allclose(M[:3, 1], -R[1], atol=1e-12)
    assert conv["lens"] == pytest.approx(100.0 * 36.0 / 64)
    # principal point left of / below the image centre -> positive shift_x, positive shift_y
    assert conv["shift_x"] == pytest.approx((32 - 20.5) / 64)
    assert conv["shift_y"] == pytest.approx((30.5 - 24) / 64)


def test_png_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    for shape in [(5, 7), (5, 7, 3), (4, 3, 4)]:
        a = rng.integers(0, 256, shape, dtype=np.uint8)
        br.write_png(tmp_path / "a.png", a)
        np.testing.assert_array_equal(br.read_png(tmp_path / "a.png"), a)


def test_missing_blender_venv_is_a_clear_error(tmp_path):
    with pytest.raises(br.BlenderRenderError, match="Blender venv python not found.*pip install 'bpy==4.5"):
        br.render_with_blender({"markers": np.zeros((1, 3))}, [look_at_camera("c", [0, 0, 2], [0, 0, 0], 50, 8, 8)],
                               tmp_path, python=tmp_path / "nope" / "python")


def test_render_failure_reports_blenders_error(tmp_path):
    import sys

    # the main venv has no bpy: the script must fail and the wrapper must say why
    with pytest.raises(br.BlenderRenderError, match="(?s)render failed.*bpy"):
        br.render_with_blender({"markers": np.zeros((1, 3))}, [look_at_camera("c", [0, 0, 2], [0, 0, 0], 50, 8, 8)],
                               tmp_path, python=sys.executable)


def test_bad_scene_and_cameras_rejected(tmp_path):
    cam = look_at_camera("c", [0, 0, 2], [0, 0, 0], 50, 8, 8)
    with pytest.raises(ValueError, match="unknown scene keys"):
        br.render_with_blender({"bodyverts": np.zeros((1, 3, 3))}, [cam], tmp_path, python=__file__)
    bad = dict(cam, R=(2 * np.eye(3)).tolist())
    with pytest.raises(ValueError, match="proper rotation"):
        br.render_with_blender({"markers": np.zeros((1, 3))}, [bad], tmp_path, python=__file__)
    with pytest.raises(ValueError, match="NaN"):
        br.render_with_blender({"markers": np.full((1, 3), np.nan)}, [cam], tmp_path, python=__file__)


# --- Blender ----------------------------------------------------------------------------------


@needs_blender
def test_known_points_project_to_expected_pixels(tmp_path):
    # non-square image, principal point off centre, two cameras; bright emissive markers
    cams = [
        look_at_camera("a", [0.2, 1.3, 2.0], [0.0, 1.0, 0.0], 90.0, 64, 48, cx=24.0, cy=27.5),
        look_at_camera("b", [2.2, 0.6, -0.4], [0.0, 1.0, 0.0], 70.0, 48, 64, cx=26.0, cy=29.0),
    ]
    markers = np.array([[0.2, 1.18, 0.05], [-0.25, 0.78, -0.1], [0.1, 0.9, 0.45]])
    log = br.render_with_blender({"markers": markers, "marker_radius": 0.04}, cams, tmp_path, samples=4,
                                 denoise="off", threads=2)
    assert log["renderer"] == "Blender Cycles" and log["blender_version"].startswith("4.5")
    for c in cams:
        m = br.read_png(tmp_path / "masks" / c["name"] / "000000.png").astype(np.float64) / 255.0
        img = br.read_png(tmp_path / "images" / c["name"] / "000000.png")
        assert m.shape == (c["height"], c["width"]) and img.shape == (c["height"], c["width"], 3)
        uv = br.project_opencv(c["K"], c["R"], c["t"], markers)
        assert np.linalg.norm(uv[:, None] - uv[None], axis=2)[np.triu_indices(3, 1)].min() > 12  # apart
        vv, uu = np.mgrid[0:c["height"], 0:c["width"]]
        for p in uv:
            sel = (np.abs(uu - p[0]) < 5.5) & (np.abs(vv - p[1]) < 5.5)
            w = m * sel
            assert w.sum() > 2.0, (c["name"], p)
            centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
            np.testing.assert_allclose(centroid, p, atol=0.35, err_msg=c["name"])
            # and the image is bright (emissive, white) there
            assert img[sel].min(axis=1).max() > 200
        assert m[m > 0].size < 0.2 * m.size  # the rest is background


@pytest.fixture(scope="module")
def skirt_render(tmp_path_factory):
    if not br.blender_python().exists():
        pytest.skip(f"Blender venv missing ({br.blender_python()}); {br.INSTALL_HINT}")
    sc = skirt_on_sphere(n_frames=2)
    garment = np.stack([sc["garment_rest"], sc["garment_rest"] + [0.0, -0.03, 0.0]])
    scene = dict(body_verts=sc["body_frames"], body_faces=sc["body_faces"], body_uv=sc["body_uv"],
                 garment_verts=garment, garment_faces=sc["garment_faces"], garment_uv=sc["garment_uv"],
                 frame_ids=np.array([10, 11]))
    cams = ring_cameras(2, 64)
    out = tmp_path_factory.mktemp("skirt")
    log = br.render_with_blender(scene, cams, out, samples=4, seed=3, threads=2)
    return scene, cams, out, log


@needs_blender
def test_skirt_render_files_masks_and_texture(skirt_render):
    scene, cams, out, log = skirt_render
    assert sorted(log["cameras"]) == ["cam00", "cam01"] and log["frames"] == [10, 11]
    for c in cams:
        for k, fid in enumerate((10, 11)):
            img = br.read_png(out / "images" / c["name"] / f"{fid:06d}.png")
            m = br.read_png(out / "masks" / c["name"] / f"{fid:06d}.png")
            assert img.shape == (64, 64, 3) and m.shape == (64, 64)
            fg = m > 127
            # every projected vertex of body and garment lands on the mask (1 px slack at edges)
            pts = np.concatenate([scene["body_verts"][k], scene["garment_verts"][k]])
            uv = np.round(br.project_opencv(c["K"], c["R"], c["t"], pts)).astype(int)
            grown = fg | np.roll(fg, 1, 0) | np.roll(fg, -1, 0) | np.roll(fg, 1, 1) | np.roll(fg, -1, 1)
            assert grown[uv[:, 1], uv[:, 0]].mean() > 0.99
            # nothing outside the subject's projected bounding box
            lo, hi = uv.min(0) - 2, uv.max(0) + 2
            box = np.zeros_like(fg)
            box[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] = True
            assert not fg[~box].any()
            # background is the constant colour; the subject is textured (checker/stripes)
            bg = np.round(np.asarray(br.DEFAULT_LOOK["background"]) * 255)
            assert np.abs(img[m == 0].astype(float) - bg).max() <= 1
            assert img[fg].astype(float).std(axis=0).mean() > 15


@needs_blender
def test_render_is_deterministic(skirt_render, tmp_path):
    scene, cams, out, _ = skirt_render
    one = {k: (v[:1] if k.endswith("_verts") or k == "frame_ids" else v) for k, v in scene.items()}
    br.render_with_blender(one, cams[:1], tmp_path, samples=4, seed=3, threads=2)
    a = (out / "images" / "cam00" / "000010.png").read_bytes()
    b = (tmp_path / "images" / "cam00" / "000010.png").read_bytes()
    assert a == b


@needs_blender
def test_garment_casts_shadow_on_body(tmp_path):
    # uniform grey materials and a sun from straight above: the body under the skirt's brim is
    # darker than the body above it (ray-traced shadow), with the brim itself lit
    sc = skirt_on_sphere(n_frames=1)
    bv, bf, buv = uv_sphere(0.15, (0.0, 1.0, 0.0))
    grey = [[0.7, 0.7, 0.7], [0.7, 0.7, 0.7]]
    scene = dict(body_verts=bv[None], body_faces=bf, body_uv=buv, garment_verts=sc["garment_rest"][None],
                 garment_faces=sc["garment_faces"], garment_uv=sc["garment_uv"])
    cam = look_at_camera("side", [0.0, 0.95, 1.6], [0.0, 0.95, 0.0], 160.0, 64, 64)
    look = {"body_colors": grey, "garment_colors": grey, "sun_direction": [0.0, -1.0, -0.15],
            "world_strength": 0.1}
    br.render_with_blender(scene, [cam], tmp_path, samples=8, threads=2, look=look)
    img = br.read_png(tmp_path / "images" / "side" / "000000.png").astype(float).mean(axis=2)

    def px(p):
        u, v = br.project_opencv(cam["K"], cam["R"], cam["t"], np.asarray([p]))[0]
        return img[int(round(v)) - 1:int(round(v)) + 2, int(round(u)) - 1:int(round(u)) + 2].mean()

    # front of the sphere: 6 cm below the brim's waistband (in its shadow) vs 12 cm above centre
    front_below = px([0.0, 1.0 - 0.06, np.sqrt(0.15**2 - 0.06**2)])
    front_above = px([0.0, 1.0 + 0.12, np.sqrt(0.15**2 - 0.12**2)])
    assert front_below < 0.6 * front_above, (front_below, front_above)
