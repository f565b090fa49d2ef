"""Small synthetic inputs for the usd_io tests: a skinned cylinder with 3 joints, a grid
garment hanging from its top row, and Gaussians bound to the garment's triangles."""
from __future__ import annotations

import numpy as np
import pytest

import usd_io  # first: registers the schema plugin before anything touches USD's registry

FPS = 25.0
PROVENANCE = {"stage": "test", "key": "0123abcd", "tool": "avatarbake-test", "params": {"seed": 1, "frames": [0, 9]}}


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def linear_blend_skinning(rest, indices, weights, world_pose, bind_world) -> np.ndarray:
    """Reference LBS in the column-vector convention usd_io documents."""
    skinning = world_pose @ np.linalg.inv(bind_world)  # (J,4,4)
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)
    per_joint = np.einsum("jab,vb->vja", skinning, homogeneous)[..., :3]  # (V,J,3)
    return np.einsum("vk,vka->va", weights, np.take_along_axis(per_joint, indices[..., None], axis=1))


def world_from_local(local, parents) -> np.ndarray:
    world = np.array(local, dtype=np.float64)
    for joint, parent in enumerate(parents):
        if parent >= 0:
            world[..., joint, :, :] = world[..., parent, :, :] @ local[..., joint, :, :]
    return world


@pytest.fixture(scope="session")
def cylinder_rig():
    """A 1.2 m cylinder along +Y skinned to root/spine/chest, 10 frames of bending."""
    rings, segments, radius = 7, 8, 0.1
    heights = np.linspace(0.0, 1.2, rings)
    angles = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    vertices = np.array([[radius * np.cos(a), y, radius * np.sin(a)] for y in heights for a in angles], np.float32)
    faces = []
    for ring in range(rings - 1):
        for s in range(segments):
            a, b = ring * segments + s, ring * segments + (s + 1) % segments
            faces += [[a, a + segments, b], [b, a + segments, b + segments]]
    uv = np.array([[s / segments, y / 1.2] for y in heights for s in range(segments)], np.float32)
    parents = np.array([-1, 0, 1])
    bind = np.repeat(np.eye(4)[None], 3, axis=0)
    bind[:, 1, 3] = [0.0, 0.4, 0.8]
    bind_local = bind.copy()
    bind_local[1:, 1, 3] = 0.4
    indices = np.zeros((len(vertices), 2), np.int32)
    weights = np.zeros((len(vertices), 2), np.float32)
    for v, (_, y, _) in enumerate(vertices):
        t = min(y / 0.4, 2.0)
        joint = min(int(t), 2)
        frac = t - joint if joint < 2 else 0.0
        indices[v] = [joint, min(joint + 1, 2)]
        weights[v] = [1.0 - frac, frac]
    frames = 10
    local = np.repeat(bind_local[None], frames, axis=0)
    for frame in range(frames):
        local[frame, 0, :3, 3] = [0.01 * frame, 0.0, 0.0]  # the root walks along x
        for joint in (1, 2):
            local[frame, joint, :3, :3] = rotation_z(0.05 * frame)
    return dict(
        rest_vertices=vertices, faces=np.array(faces, np.int32), uv=uv, joint_names=["root", "spine", "chest"],
        parents=parents, bind_transforms=bind, skin_indices=indices, skin_weights=weights,
        joint_local_transforms=local,
    )


@pytest.fixture(scope="session")
def grid_garment():
    """A 6x6-vertex 0.5 m square skirt panel at the cylinder's middle; top row attached."""
    side = 6
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side))
    rest = np.stack([0.5 * u.ravel() - 0.25, 0.9 - 0.5 * v.ravel(), np.full(side * side, 0.15)], axis=1).astype(np.float32)
    faces = []
    for i in range(side - 1):
        for j in range(side - 1):
            a = i * side + j
            faces += [[a, a + side, a + 1], [a + 1, a + side, a + side + 1]]
    attached = np.arange(side)
    rng = np.random.default_rng(3)
    barycentrics = rng.dirichlet(np.ones(3), size=side).astype(np.float32)
    return dict(
        rest_points=rest, faces=np.array(faces, np.int32), uv=np.stack([u.ravel(), v.ravel()], 1).astype(np.float32),
        attachment_vertex_ids=attached, attachment_body_face_ids=np.arange(side, dtype=np.int32) + 40,
        attachment_barycentrics=barycentrics,
    )


def random_splats(count: int, degree: int, seed: int, faces: int | None = None) -> usd_io.GaussianSplats:
    rng = np.random.default_rng(seed)
    quaternions = rng.standard_normal((count, 4)).astype(np.float32)
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    splats = usd_io.GaussianSplats(
        positions=rng.uniform(-0.5, 0.5, (count, 3)).astype(np.float32),
        orientations=quaternions,
        scales=np.exp(rng.uniform(-6, -2, (count, 3))).astype(np.float32),
        opacities=rng.uniform(0.01, 0.99, count).astype(np.float32),
        sh_coefficients=rng.standard_normal((count, (degree + 1) ** 2, 3)).astype(np.float32),
    )
    if faces is not None:
        local_rotations = rng.standard_normal((count, 4)).astype(np.float32)
        splats.parent_face_index = rng.integers(0, faces, count).astype(np.int32)
        splats.local_offsets = rng.normal(0, 0.3, (count, 3)).astype(np.float32)
        splats.local_rotations = local_rotations / np.linalg.norm(local_rotations, axis=1, keepdims=True)
        splats.local_log_scales = rng.uniform(-3, 0, (count, 3)).astype(np.float32)
    return splats


@pytest.fixture(scope="session")
def built_asset(tmp_path_factory, cylinder_rig, grid_garment):
    """body.usdc, garment.usdc, gaussians.usdc, physics.usda and asset.usda in one folder."""
    folder = tmp_path_factory.mktemp("asset")
    body = usd_io.write_body_rig(folder / "body.usdc", fps=FPS, provenance=PROVENANCE, **cylinder_rig)
    garment = usd_io.write_garment(
        folder / "garment.usdc", fps=FPS, provenance=PROVENANCE, physics={"youngsModulus": 2.0e5}, **grid_garment
    )
    gaussians = usd_io.write_gaussians(
        folder / "gaussians.usdc", fps=FPS, provenance=PROVENANCE,
        body=random_splats(30, 3, seed=1, faces=len(cylinder_rig["faces"])),
        garment=random_splats(20, 1, seed=2, faces=len(grid_garment["faces"])),
    )
    physics = usd_io.write_physics_overlay(
        folder / "physics.usda", fps=FPS, provenance=PROVENANCE,
        physics={"youngsModulus": 3.5e5, "density": 250.0, "restShapeAlpha": 0.97}, body_friction=0.4,
    )
    asset = usd_io.write_asset(
        folder / "asset.usda", body_path=body, garment_path=garment, gaussians_path=gaussians,
        physics_path=physics, fps=FPS, provenance=PROVENANCE,
    )
    return dict(folder=folder, body=body, garment=garment, gaussians=gaussians, physics=physics, asset=asset)


def assert_no_validation_errors(path, **kwargs):
    errors = usd_io.validation_errors(path, **kwargs)
    assert errors == [], "\n".join(map(str, errors))
