"""The capture format: a valid capture round-trips, and each kind of bad input gets its own
error naming the file and the problem."""
from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from stages.capture import CaptureError, load_capture, read_ply, validate_capture, write_capture, write_ply
from stages.capture.format import SUPPORTED_SCHEMA_KEYWORDS, check_json_schema, load_capture_schema, png_size


def only_problem(capture) -> CaptureError:
    """The capture must have exactly one problem (so each corruption maps to one error)."""
    problems = validate_capture(capture)
    assert len(problems) == 1, [str(p) for p in problems]
    with pytest.raises(CaptureError) as raised:
        load_capture(capture)
    assert str(raised.value).startswith(str(problems[0]))
    return problems[0]


def edit_json(path, edit):
    value = json.loads(path.read_text())
    edit(value)
    path.write_text(json.dumps(value))


# --- the valid capture ----------------------------------------------------------------------

def test_written_capture_is_valid_and_round_trips(pristine_capture, tiny_arrays):
    assert validate_capture(pristine_capture) == []
    capture = load_capture(pristine_capture)
    a = tiny_arrays
    assert capture.fps == a["fps"] and capture.up_axis == "Y" and capture.meters_per_unit == 1
    assert (capture.frame_start, capture.frame_end) == (0, len(a["garment_frames"]) - 1)
    # Vertices are stored as float32: micrometre round-off, nothing more.
    np.testing.assert_allclose(capture.garment_frames, a["garment_frames"], atol=1e-6)
    np.testing.assert_array_equal(capture.garment_faces, a["garment_faces"])
    np.testing.assert_allclose(capture.garment_uv, a["garment_uv"], atol=1e-6)
    np.testing.assert_allclose(capture.body_frames, a["body_frames"], atol=1e-6)
    rig, original = capture.body_rig, a["body_rig"]
    np.testing.assert_array_equal(rig.local_transforms, original.local_transforms)
    np.testing.assert_array_equal(rig.parents, original.parents)
    assert list(rig.joint_names) == list(original.joint_names)
    np.testing.assert_array_equal(capture.attachment.vertex_ids, a["attachment"].vertex_ids)
    np.testing.assert_allclose(capture.attachment.barycentric, a["attachment"].barycentric)
    assert [c.to_json() for c in capture.clips] == [c.to_json() for c in a["clips"]]
    for camera in a["cameras"]:
        loaded = capture.cameras[camera.name]
        np.testing.assert_allclose(loaded.R, camera.R)
        np.testing.assert_allclose(loaded.K, camera.K)
    np.testing.assert_array_equal(capture.read_image("cam03", 4), a["images"]["cam03"][4])
    np.testing.assert_array_equal(capture.read_mask("cam05", 1), a["masks"]["cam05"][1])
    assert capture.clip("test").frames.tolist() == [3, 4, 5]


def test_rig_arrays_load_without_pickle(pristine_capture):
    with np.load(pristine_capture / "body" / "rig.npz", allow_pickle=False) as rig:
        assert rig["joint_names"].dtype.kind == "U"
        assert rig["local_transforms"].shape[0] == 6


# --- one error per kind of bad input ----------------------------------------------------------

def test_missing_frame(capture_copy):
    (capture_copy / "garment" / "000003.ply").unlink()
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000003.ply")
    assert "missing frame 3" in problem.problem


def test_garment_topology_change(capture_copy):
    path = capture_copy / "garment" / "000002.ply"
    mesh = read_ply(path)
    write_ply(path, mesh.vertices, mesh.faces[:-1])
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000002.ply")
    assert "topology changes" in problem.problem


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_vertex(capture_copy, bad):
    path = capture_copy / "garment" / "000001.ply"
    mesh = read_ply(path)
    mesh.vertices[17, 1] = bad
    write_ply(path, mesh.vertices, mesh.faces)
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000001.ply")
    assert "non-finite (NaN/inf)" in problem.problem and "vertex 17" in problem.problem


def test_zero_area_faces(capture_copy):
    path = capture_copy / "garment" / "000004.ply"
    mesh = read_ply(path)
    mesh.vertices[30:40] = mesh.vertices[30]  # collapse a patch: its faces have no area
    write_ply(path, mesh.vertices, mesh.faces)
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000004.ply")
    assert "zero-area faces" in problem.problem


def test_a_sliver_is_tolerated(tmp_path, tiny_arrays):
    """Below the tolerance (0.1 % of faces) a degenerate face is not an error."""
    frames = tiny_arrays["garment_frames"].copy()
    faces = np.concatenate([tiny_arrays["garment_faces"]] * 3)  # enough faces for 1 to be < 0.1 %
    faces = np.concatenate([faces, [[0, 0, 1]]])
    arrays = dict(tiny_arrays, garment_frames=frames, garment_faces=faces)
    assert validate_capture(write_capture(tmp_path / "capture", **arrays)) == []


def test_camera_referenced_but_not_defined(capture_copy):
    edit_json(capture_copy / "cameras.json", lambda doc: doc["cameras"].pop(3))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("capture.json")
    assert "camera 'cam03' is referenced but not defined" in problem.problem


def test_images_of_an_unknown_camera(capture_copy):
    shutil.copytree(capture_copy / "images" / "cam00", capture_copy / "images" / "cam99")
    problem = only_problem(capture_copy)
    assert problem.file.endswith("images/cam99")
    assert "'cam99'" in problem.problem and "not defined" in problem.problem


def test_image_size_not_matching_camera(capture_copy):
    import cv2

    cv2.imwrite(str(capture_copy / "images" / "cam01" / "000002.png"), np.zeros((20, 30, 3), np.uint8))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("images/cam01/000002.png")
    assert "is 30x20 but camera 'cam01' is 24x32" in problem.problem


def test_non_finite_rotation(capture_copy):
    edit_json(capture_copy / "cameras.json", lambda doc: doc["cameras"][2]["R"][1].__setitem__(1, float("nan")))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("cameras.json")
    assert "camera 'cam02': rotation R has non-finite entries" in problem.problem


@pytest.mark.parametrize("scale, mirror", [(1.05, False), (1.0, True)])
def test_non_orthonormal_rotation(capture_copy, scale, mirror):
    def edit(doc):
        R = np.array(doc["cameras"][5]["R"]) * scale
        if mirror:
            R[0] *= -1  # orthogonal but a reflection: det -1
        doc["cameras"][5]["R"] = R.tolist()

    edit_json(capture_copy / "cameras.json", edit)
    problem = only_problem(capture_copy)
    assert problem.file.endswith("cameras.json")
    assert "camera 'cam05': rotation R is not orthonormal" in problem.problem


def test_attachment_vertex_out_of_range(capture_copy, tiny_arrays):
    num_vertices = tiny_arrays["garment_frames"].shape[1]
    edit_json(capture_copy / "garment" / "attachment.json", lambda doc: doc["vertex_ids"].__setitem__(0, num_vertices + 5))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/attachment.json")
    assert f"vertex id {num_vertices + 5} is out of range" in problem.problem


@pytest.mark.parametrize("damage", ["truncate", "garbage", "bitflip"])
def test_unreadable_image(capture_copy, damage):
    path = capture_copy / "images" / "cam06" / "000005.png"
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(b"this is not an image at all")
    else:
        data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("images/cam06/000005.png")
    assert problem.problem.startswith("unreadable image")


def test_truncated_mesh_file(capture_copy):
    path = capture_copy / "garment" / "000001.ply"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000001.ply")
    assert "truncated" in problem.problem


def test_manifest_path_escaping_with_dotdot(capture_copy):
    outside = capture_copy.parent / "elsewhere"
    shutil.copytree(capture_copy / "images", outside)
    edit_json(capture_copy / "capture.json", lambda m: m["paths"].__setitem__("images", "../elsewhere"))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("capture.json")
    assert "'..'" in problem.problem and "leave the capture folder" in problem.problem


def test_symlink_pointing_outside_is_refused(capture_copy):
    outside = capture_copy.parent / "elsewhere"
    shutil.move(capture_copy / "images", outside)
    os.symlink(outside, capture_copy / "images")
    problem = only_problem(capture_copy)
    assert problem.file.endswith("capture.json")
    assert "outside the capture folder" in problem.problem


def test_symlinked_file_pointing_outside_is_refused(capture_copy):
    outside = capture_copy.parent / "frame.ply"
    shutil.move(capture_copy / "garment" / "000002.ply", outside)
    os.symlink(outside, capture_copy / "garment" / "000002.ply")
    problem = only_problem(capture_copy)
    assert problem.file.endswith("garment/000002.ply")
    assert "outside the capture folder" in problem.problem


def test_manifest_schema_errors_name_the_key(capture_copy):
    edit_json(capture_copy / "capture.json", lambda m: (m.pop("fps"), m.__setitem__("upAxis", "Z")))
    problems = [str(p) for p in validate_capture(capture_copy)]
    assert any("capture.json" in p and "missing required key 'fps'" in p for p in problems)
    assert any("upAxis: must be 'Y'" in p for p in problems)


def test_rig_with_missing_frames(capture_copy):
    path = capture_copy / "body" / "rig.npz"
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["local_transforms"] = arrays["local_transforms"][:-1]
    np.savez(path, **arrays)
    problem = only_problem(capture_copy)
    assert problem.file.endswith("body/rig.npz")
    assert "missing frames" in problem.problem


def test_overlapping_clips(capture_copy):
    edit_json(capture_copy / "capture.json", lambda m: m["clips"][1].__setitem__("start", 2))
    problem = only_problem(capture_copy)
    assert "overlap" in problem.problem


# --- the readers and the writer ------------------------------------------------------------------

def test_ascii_ply_and_its_truncation(tmp_path):
    path = tmp_path / "mesh.ply"
    header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
             "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    path.write_text(header + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    mesh = read_ply(path)
    assert mesh.vertices.shape == (3, 3) and mesh.faces.tolist() == [[0, 1, 2]]
    path.write_text(header + "0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(CaptureError, match="truncated"):
        read_ply(path)


def test_png_check_reads_size(pristine_capture):
    assert png_size(pristine_capture / "images" / "cam00" / "000000.png") == (24, 32)


def test_schema_uses_only_checked_keywords():
    """If someone adds a keyword our checker ignores, this fails instead of silently passing."""
    def walk(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("properties", "$defs"):
                    for sub in value.values():
                        yield from walk(sub)
                else:
                    yield key
                    if key in ("items", "additionalProperties", "anyOf"):
                        yield from walk(value)
        elif isinstance(node, list):
            for sub in node:
                yield from walk(sub)

    assert set(walk(load_capture_schema())) <= SUPPORTED_SCHEMA_KEYWORDS
    with pytest.raises(ValueError, match="unsupported"):
        check_json_schema(1, {"oneOf": []})


def test_failed_write_keeps_the_previous_capture(pristine_capture, tiny_arrays, tmp_path):
    target = tmp_path / "capture"
    shutil.copytree(pristine_capture, target)
    before = sorted(p.relative_to(target) for p in target.rglob("*"))
    bad = tiny_arrays["garment_frames"].copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(CaptureError, match="non-finite"):
        write_capture(target, **dict(tiny_arrays, garment_frames=bad))
    assert sorted(p.relative_to(target) for p in target.rglob("*")) == before
    assert validate_capture(target) == []
    assert [p.name for p in tmp_path.iterdir()] == ["capture"]  # no temp folders left behind


def test_rewrite_replaces_the_capture(pristine_capture, tiny_arrays, tmp_path):
    target = tmp_path / "capture"
    shutil.copytree(pristine_capture, target)
    moved = tiny_arrays["garment_frames"] + np.array([0.0, 0.01, 0.0])
    write_capture(target, **dict(tiny_arrays, garment_frames=moved))
    np.testing.assert_allclose(load_capture(target).garment_frames, moved, atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["capture"]


def test_rig_only_capture_poses_the_body_by_lbs(tmp_path, tiny_arrays):
    target = write_capture(tmp_path / "capture", **dict(tiny_arrays, body_frames=None))
    capture = load_capture(target)
    assert capture.body_frames is None
    np.testing.assert_allclose(capture.body_vertex_frames(), tiny_arrays["body_frames"], atol=1e-5)


def test_meshes_may_share_the_first_frames_faces(tmp_path, tiny_arrays, pristine_capture):
    target = write_capture(tmp_path / "capture", faces_in_every_frame=False, **tiny_arrays)
    assert read_ply(target / "garment" / "000003.ply").faces.shape == (0, 3)
    size = lambda folder: sum(p.stat().st_size for p in (folder / "garment").glob("*.ply"))  # noqa: E731
    assert size(target) < 0.6 * size(pristine_capture)
    capture = load_capture(target)
    np.testing.assert_array_equal(capture.garment_faces, tiny_arrays["garment_faces"])
    np.testing.assert_allclose(capture.garment_frames, tiny_arrays["garment_frames"], atol=1e-6)
    # Sharing faces does not hide a vertex-count change.
    mesh = read_ply(target / "garment" / "000004.ply")
    write_ply(target / "garment" / "000004.ply", mesh.vertices[:-1], mesh.faces)
    assert "topology changes" in str(validate_capture(target)[0])


def test_camera_ring_sees_the_subject_in_opencv_convention():
    from stages.capture import make_cameras, make_mannequin

    cameras = make_cameras()
    assert len(cameras) >= 8
    body = make_mannequin().vertices
    centers = np.array([c.center for c in cameras])
    np.testing.assert_allclose(np.hypot(centers[:, 0], centers[:, 2]), 3.6)
    angles = np.sort(np.degrees(np.arctan2(centers[:, 0], centers[:, 2])) % 360)
    np.testing.assert_allclose(np.diff(angles), 360 / len(cameras))  # evenly round the subject
    for camera in cameras:
        np.testing.assert_allclose(camera.R @ camera.R.T, np.eye(3), atol=1e-12)
        depth = (body @ camera.R.T + camera.t)[:, 2]
        assert depth.min() > 0  # z forward: the subject is in front
        pixels = camera.project(body + [0.0, 0.0, 0.8])  # still in view after walking 0.8 m
        assert pixels.min() >= 0 and pixels[:, 0].max() < camera.width and pixels[:, 1].max() < camera.height
        head, foot = camera.project(np.array([[0, 1.7, 0], [0, 0.05, 0]]))
        assert head[1] < foot[1]  # y down


# --- physics-only captures ------------------------------------------------------------------

def physics_only(capture):
    """Drop the cameras, images and masks: tracked meshes and the body only."""
    def edit(doc):
        doc["cameras"] = []
        for key in ("cameras", "images", "masks"):
            doc["paths"].pop(key, None)
    edit_json(capture / "capture.json", edit)
    for folder in ("images", "masks"):
        shutil.rmtree(capture / folder)
    (capture / "cameras.json").unlink()


def test_a_capture_without_cameras_is_valid_for_physics(capture_copy):
    physics_only(capture_copy)
    assert validate_capture(capture_copy) == []
    cap = load_capture(capture_copy)
    assert cap.cameras == {} and cap.image_paths == {} and cap.mask_paths is None
    assert cap.garment_frames.shape[0] == cap.num_frames


def test_cameras_listed_without_their_paths_is_an_error(capture_copy):
    edit_json(capture_copy / "capture.json", lambda doc: doc["paths"].pop("images"))
    problem = only_problem(capture_copy)
    assert problem.file.endswith("capture.json") and "paths.images is required" in problem.problem


def test_masks_without_cameras_is_an_error(capture_copy):
    physics_only(capture_copy)
    edit_json(capture_copy / "capture.json", lambda doc: doc["paths"].update(masks="masks"))
    problem = only_problem(capture_copy)
    assert "'cameras' is empty" in problem.problem


# --- image layouts ----------------------------------------------------------------------------

@pytest.mark.parametrize("kind,array,needs", [
    ("images", np.zeros((32, 24, 3), np.uint16), "8 bits a channel"),     # 16-bit RGB
    ("images", np.zeros((32, 24), np.uint8), "RGB or RGBA"),              # 1-channel
    ("masks", np.zeros((32, 24), np.uint16), "8 bits a channel"),         # 16-bit grey
])
def test_image_bit_depth_and_channels_are_checked(capture_copy, kind, array, needs):
    import cv2

    path = capture_copy / kind / "cam02" / "000003.png"
    assert cv2.imwrite(str(path), array)
    problem = only_problem(capture_copy)
    assert problem.file.endswith(f"{kind}/cam02/000003.png") and needs in problem.problem


def test_a_huge_declared_image_is_refused_before_inflating(capture_copy):
    import struct
    import zlib

    path = capture_copy / "images" / "cam01" / "000002.png"
    header = struct.pack(">IIBBBBB", 40000, 40000, 8, 2, 0, 0, 0)
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    # a small file whose data would inflate to 4.8 GB
    body = zlib.compress(b"\0" * (1 << 20))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", body) + chunk(b"IEND", b""))
    problem = only_problem(capture_copy)
    assert "40000x40000" in problem.problem and "at most" in problem.problem
