"""Garments: sizes, UVs, an attachment band that lies on the body, not intersecting it."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stages.capture import GARMENTS, make_garment, make_mannequin, make_motion
from stages.capture.garments import MIN_CLEARANCE, closest_points_on_mesh


@pytest.fixture(scope="module")
def body():
    return make_mannequin()


@pytest.fixture(scope="module", params=GARMENTS)
def garment(request, body):
    return make_garment(request.param, body)


def boundary_loops(faces):
    mesh = trimesh.Trimesh(faces=faces, vertices=np.zeros((faces.max() + 1, 3)), process=False)
    edges = mesh.edges_sorted
    unique, count = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[count == 1]
    # Count connected components of the boundary edges.
    parent = {}

    def find(v):
        while parent.setdefault(v, v) != v:
            v = parent[v]
        return v

    for a, b in boundary:
        parent[find(a)] = find(b)
    return len({find(v) for v in boundary.ravel()})


def test_size_topology_and_uvs(garment):
    assert 2_000 <= len(garment.vertices) <= 20_000
    faces = garment.faces
    assert faces.min() == 0 and faces.max() == len(garment.vertices) - 1
    tri = garment.vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() > 1e-6
    mesh = trimesh.Trimesh(garment.vertices, faces, process=False)
    assert mesh.is_winding_consistent
    assert garment.uv.shape == (len(garment.vertices), 2)
    assert garment.uv.min() >= 0 and garment.uv.max() <= 1
    # UVs are a valid unfolding: no UV triangle is flipped.
    uv = garment.uv[faces]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert np.all(signed > 0) or np.all(signed < 0)


def test_shape_of_each_kind(garment):
    v = garment.vertices
    radius = np.hypot(v[:, 0], v[:, 2] + 0.01)
    top, bottom = v[:, 1] > v[:, 1].max() - 0.03, v[:, 1] < v[:, 1].min() + 0.03
    loops = boundary_loops(garment.faces)
    if garment.kind == "skirt":
        assert radius[bottom].mean() > 1.8 * radius[top].mean()  # flared
        assert 0.45 < v[:, 1].min() < 0.6  # knee length
        assert loops == 2  # waist and hem
    elif garment.kind == "dress":
        assert v[:, 1].min() < 0.2 and v[:, 1].max() > 1.2  # long: chest to ankles
        assert loops == 2
    else:
        front = np.abs(np.arctan2(v[:, 0], v[:, 2])) < np.radians(12)
        assert not front.any()  # open at the front
        assert v[:, 1].max() > 1.45  # over the shoulders
        assert loops == 3  # the outline and two armholes


def test_does_not_intersect_the_body(garment, body):
    tri = garment.vertices[garment.faces]
    weights = np.array([[1, 0, 0], [1 / 3, 1 / 3, 1 / 3], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5]])
    samples = np.einsum("sk,fkd->fsd", weights, tri).reshape(-1, 3)
    assert body.sdf(samples).min() >= MIN_CLEARANCE * 0.99
    # ... and against the triangle mesh itself (the SDF is only its smooth ideal).
    _, _, closest = closest_points_on_mesh(garment.vertices, body.vertices, body.faces)
    assert np.linalg.norm(garment.vertices - closest, axis=1).min() > 0.001


def test_attachment_band_lies_on_the_body(garment, body):
    a = garment.attachment
    assert len(a.vertex_ids) >= 50
    assert a.barycentric.min() >= 0 and np.allclose(a.barycentric.sum(axis=1), 1)
    assert np.all((a.normal_offset > 0) & (a.normal_offset < 0.02))  # just off the skin, outside
    np.testing.assert_allclose(a.positions(body.vertices, body.faces), garment.vertices[a.vertex_ids], atol=1e-9)
    # The band is the top of the garment (waistband / bust band / shoulders).
    assert garment.vertices[a.vertex_ids, 1].min() > np.percentile(garment.vertices[:, 1], 90)


def test_attachment_follows_a_posed_body(garment, body):
    posed = body.pose(make_motion("walk", 20, 25.0).local_transforms[-1])
    attached = garment.attachment.positions(posed, body.faces)
    _, _, closest = closest_points_on_mesh(attached, posed, body.faces)
    distance = np.linalg.norm(attached - closest, axis=1)
    np.testing.assert_allclose(distance, garment.attachment.normal_offset, atol=2e-3)


def test_resolution_parameter_and_determinism(body):
    tiny = make_garment("dress", body, resolution=0.25)
    assert 100 < len(tiny.vertices) < 600
    again = make_garment("dress", body, resolution=0.25)
    np.testing.assert_array_equal(tiny.vertices, again.vertices)
