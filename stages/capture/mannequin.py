"""A procedural, watertight humanoid body with a skeleton, skin weights and UVs.

The body is an implicit surface: a smooth union (log-sum-exp smooth-min) of capsules and
ellipsoids, each attached rigidly to one joint, polygonised with surface nets on a regular
grid and projected back onto the zero level. Surface nets on a closed, padded field gives a
closed mesh by construction; the only way it can be non-manifold is a "checkerboard" grid face
(four sign changes around one square), which we detect and avoid by nudging the grid.

Coordinates: metres, +Y up, the character faces +Z, its left is +X. Bind pose: A-pose with the
arms 40 degrees below horizontal and the feet apart, so that skirts and coats have room.

`make_mannequin()` is deterministic (no randomness anywhere) and takes about a second.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from . import skinning
from .format import BodyRig

# (name, parent, bind-pose world position). Order = hierarchy order (parents first).
_ARM_DOWN = np.radians(40.0)
_ARM_DIR = np.array([np.cos(_ARM_DOWN), -np.sin(_ARM_DOWN), 0.0])


def _skeleton_table():
    shoulder = np.array([0.185, 1.43, 0.0])
    elbow = shoulder + 0.28 * _ARM_DIR
    wrist = elbow + 0.25 * _ARM_DIR
    rows = [
        ("pelvis", None, (0.0, 0.95, 0.0)),
        ("spine_01", "pelvis", (0.0, 1.05, -0.005)),
        ("spine_02", "spine_01", (0.0, 1.17, -0.01)),
        ("spine_03", "spine_02", (0.0, 1.30, -0.01)),
        ("neck", "spine_03", (0.0, 1.47, -0.015)),
        ("head", "neck", (0.0, 1.58, 0.0)),
    ]
    for side, sx in (("l", 1.0), ("r", -1.0)):
        m = np.array([sx, 1.0, 1.0])
        rows += [
            (f"clavicle_{side}", "spine_03", tuple(m * (0.03, 1.42, 0.0))),
            (f"upperarm_{side}", f"clavicle_{side}", tuple(m * shoulder)),
            (f"lowerarm_{side}", f"upperarm_{side}", tuple(m * elbow)),
            (f"hand_{side}", f"lowerarm_{side}", tuple(m * wrist)),
        ]
    for side, sx in (("l", 1.0), ("r", -1.0)):
        m = np.array([sx, 1.0, 1.0])
        rows += [
            (f"thigh_{side}", "pelvis", tuple(m * (0.095, 0.90, 0.0))),
            (f"calf_{side}", f"thigh_{side}", tuple(m * (0.105, 0.49, 0.005))),
            (f"foot_{side}", f"calf_{side}", tuple(m * (0.11, 0.08, -0.01))),
            (f"ball_{side}", f"foot_{side}", tuple(m * (0.11, 0.025, 0.12))),
        ]
    return rows


SKELETON = _skeleton_table()
JOINT_NAMES = [row[0] for row in SKELETON]
PARENTS = np.array([-1 if row[1] is None else JOINT_NAMES.index(row[1]) for row in SKELETON], np.int64)
BIND_POSITIONS = np.array([row[2] for row in SKELETON], np.float64)
JOINT = {name: i for i, name in enumerate(JOINT_NAMES)}
ARM_JOINTS = {f"{part}_{side}" for part in ("upperarm", "lowerarm", "hand") for side in "lr"}

# End points of the bones that have no child joint (for skin weights).
_BONE_TIPS = {
    "head": (0.0, 1.74, 0.0),
    "hand_l": tuple(BIND_POSITIONS[JOINT["hand_l"]] + 0.13 * _ARM_DIR),
    "hand_r": tuple((BIND_POSITIONS[JOINT["hand_l"]] + 0.13 * _ARM_DIR) * (-1, 1, 1)),
    "ball_l": (0.11, 0.025, 0.19),
    "ball_r": (-0.11, 0.025, 0.19),
}


@dataclasses.dataclass(frozen=True)
class BodyShape:
    """Radii (metres) of the body parts; the interpenetrating variant thickens limbs."""

    thigh_radius: tuple[float, float] = (0.080, 0.056)
    calf_radius: tuple[float, float] = (0.052, 0.036)
    upperarm_radius: tuple[float, float] = (0.046, 0.038)
    forearm_radius: tuple[float, float] = (0.036, 0.027)
    blend: float = 0.012  # smooth-min width: how soft the joins (armpit, crotch, neck) are


def _primitives(shape: BodyShape):
    """[(kind, joint, params)] with params in bind-pose world coordinates."""
    P = {name: BIND_POSITIONS[i] for name, i in JOINT.items()}
    prims = [
        ("ellipsoid", "pelvis", ((0.0, 0.94, -0.01), (0.165, 0.12, 0.115))),
        ("ellipsoid", "spine_01", ((0.0, 1.08, -0.005), (0.145, 0.11, 0.10))),
        ("ellipsoid", "spine_02", ((0.0, 1.20, 0.0), (0.152, 0.12, 0.105))),
        ("ellipsoid", "spine_03", ((0.0, 1.32, 0.0), (0.168, 0.13, 0.11))),
        ("capsule", "spine_03", ((-0.15, 1.405, -0.015), (0.15, 1.405, -0.015), 0.055, 0.055)),
        ("capsule", "neck", ((0.0, 1.40, -0.015), (0.0, 1.56, 0.0), 0.055, 0.048)),
        ("ellipsoid", "head", ((0.0, 1.655, 0.012), (0.082, 0.105, 0.097))),
        ("ellipsoid", "head", ((0.0, 1.61, 0.06), (0.045, 0.035, 0.05))),  # jaw/chin
    ]
    for side, sx in (("l", 1.0), ("r", -1.0)):
        s = f"_{side}"
        hand_tip = np.array(_BONE_TIPS["hand" + s])
        prims += [
            ("ellipsoid", "upperarm" + s, (tuple(P["upperarm" + s] + (-0.012 * sx, 0.01, 0)), (0.062, 0.06, 0.062))),
            ("capsule", "upperarm" + s, (P["upperarm" + s], P["lowerarm" + s], *shape.upperarm_radius)),
            ("capsule", "lowerarm" + s, (P["lowerarm" + s], P["hand" + s], *shape.forearm_radius)),
            ("capsule", "hand" + s, (P["hand" + s] + 0.02 * _ARM_DIR * (sx, 1, 1), hand_tip, 0.032, 0.026)),
            ("capsule", "thigh" + s, (P["thigh" + s] + (0.0, 0.02, 0.0), P["calf" + s], *shape.thigh_radius)),
            ("capsule", "calf" + s, (P["calf" + s], P["foot" + s], *shape.calf_radius)),
            ("capsule", "foot" + s, (P["foot" + s] + (0.0, -0.035, -0.045), np.array(_BONE_TIPS["ball" + s]) + (0, 0.012, 0), 0.042, 0.034)),
        ]
    return prims


def _capsule_distance(points, a, b, ra, rb):
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    t = np.clip((points - a) @ axis / (axis @ axis), 0.0, 1.0)
    closest = a + t[..., None] * axis
    return np.linalg.norm(points - closest, axis=-1) - (ra + t * (rb - ra))


def _ellipsoid_distance(points, center, radii):
    # Quilez's bound: exact on the surface, smooth, good enough for polygonising.
    q = (points - np.asarray(center)) / np.asarray(radii)
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / np.asarray(radii), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def body_sdf(points: np.ndarray, shape: BodyShape = BodyShape(), skinning_by_joint: np.ndarray | None = None,
             blend: float | None = None, joints: set[str] | None = None) -> np.ndarray:
    """Approximate signed distance (metres, negative inside) of the body at (..., 3) points.

    `skinning_by_joint` (J, 4, 4) poses every part rigidly with its joint (world @ inv(bind));
    the posed body is then still the union of the moved parts, so parts may overlap.
    `joints` restricts the body to the parts attached to those joints (e.g. no arms).
    """
    k = shape.blend if blend is None else blend
    points = np.asarray(points, np.float64)
    distances = []
    for kind, joint, params in _primitives(shape):
        if joints is not None and joint not in joints:
            continue
        local = points
        if skinning_by_joint is not None:
            inverse = np.linalg.inv(skinning_by_joint[JOINT[joint]])
            local = points @ inverse[:3, :3].T + inverse[:3, 3]
        distances.append(_capsule_distance(local, *params) if kind == "capsule" else _ellipsoid_distance(local, *params))
    d = np.stack(distances)
    nearest = d.min(axis=0)
    # log-sum-exp smooth minimum: order independent, C-infinity, ~ min far from the joins.
    return nearest - k * np.log(np.exp(-(d - nearest) / k).sum(axis=0))


# --------------------------------------------------------------------------------------------
# Surface nets
# --------------------------------------------------------------------------------------------


def surface_nets(field: np.ndarray, origin: np.ndarray, spacing: float):
    """Closed triangle mesh of the zero level of a sampled field (negative inside).

    The field must be positive on the whole grid boundary and free of checkerboard grid faces
    (four sign changes around one square: each would make a non-manifold edge), see
    _remove_checkerboards. Returns (vertices, faces).
    """
    inside = field < 0
    shape = np.array(field.shape)
    cell_shape = shape - 1
    cell_id = lambda i, j, k: (i * cell_shape[1] + j) * cell_shape[2] + k  # noqa: E731
    sums = np.zeros((np.prod(cell_shape), 3))
    counts = np.zeros(np.prod(cell_shape))
    quads = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        f0, f1 = field[tuple(lo)], field[tuple(hi)]
        crossing = inside[tuple(lo)] != inside[tuple(hi)]
        idx = np.argwhere(crossing)  # grid-edge start points (i, j, k)
        t = f0[crossing] / (f0[crossing] - f1[crossing])
        point = idx.astype(np.float64)
        point[:, axis] += t
        # The four cells around this edge, counter-clockwise seen from +axis (b x c = axis).
        ring = []
        for db, dc in ((-1, -1), (0, -1), (0, 0), (-1, 0)):
            cell = idx.copy()
            cell[:, b] += db
            cell[:, c] += dc
            ring.append(cell_id(cell[:, 0], cell[:, 1], cell[:, 2]))
            np.add.at(sums, ring[-1], point)
            np.add.at(counts, ring[-1], 1.0)
        ring = np.stack(ring, axis=1)
        outward_positive = inside[tuple(lo)][crossing]  # inside at the start -> normal along +axis
        ring[~outward_positive] = ring[~outward_positive][:, ::-1]
        quads.append(ring)
    quads = np.concatenate(quads)
    active = np.flatnonzero(counts)
    remap = np.full(len(counts), -1, np.int64)
    remap[active] = np.arange(len(active))
    vertices = origin + spacing * (sums[active] / counts[active, None])
    quads = remap[quads]
    # Split each quad along its shorter diagonal (better triangles on curved parts).
    d02 = np.linalg.norm(vertices[quads[:, 0]] - vertices[quads[:, 2]], axis=1)
    d13 = np.linalg.norm(vertices[quads[:, 1]] - vertices[quads[:, 3]], axis=1)
    use02 = d02 <= d13
    faces = np.concatenate([
        np.where(use02[:, None], quads[:, [0, 1, 2]], quads[:, [0, 1, 3]]),
        np.where(use02[:, None], quads[:, [0, 2, 3]], quads[:, [1, 2, 3]]),
    ])
    return vertices, faces


def _checkerboard_corners(field: np.ndarray) -> np.ndarray:
    """Grid points to flip so no grid face has the ambiguous +-+- sign pattern.

    For each ambiguous face, returns the corner whose value is nearest zero (the cheapest
    to flip: it moves the surface by less than one grid step).
    """
    inside = field < 0
    flips = []
    for axis in range(3):
        b, c = [a for a in range(3) if a != axis]
        corners = []
        for db, dc in ((0, 0), (1, 0), (1, 1), (0, 1)):
            sl = [slice(None)] * 3
            sl[b] = slice(db, inside.shape[b] - 1 + db)
            sl[c] = slice(dc, inside.shape[c] - 1 + dc)
            corners.append(tuple(sl))
        a00, a10, a11, a01 = (inside[s] for s in corners)
        ambiguous = np.argwhere((a00 == a11) & (a10 == a01) & (a00 != a10))
        for index in ambiguous:
            candidates = []
            for (db, dc) in ((0, 0), (1, 0), (1, 1), (0, 1)):
                point = index.copy()
                point[b] += db
                point[c] += dc
                candidates.append(point)
            values = [abs(field[tuple(p)]) for p in candidates]
            flips.append(candidates[int(np.argmin(values))])
    return np.array(flips, np.int64).reshape(-1, 3)


def _remove_checkerboards(field: np.ndarray, spacing: float, max_rounds: int = 20) -> np.ndarray:
    field = field.copy()
    for _ in range(max_rounds):
        flips = _checkerboard_corners(field)
        if len(flips) == 0:
            return field
        index = tuple(flips.T)
        # Flip the sign with a tiny magnitude: the crossing moves onto the grid point.
        field[index] = np.where(field[index] < 0, 1e-4, -1e-4) * spacing
    raise RuntimeError("could not remove ambiguous grid faces from the body field")


def _project_to_surface(vertices, sdf, iterations=4, eps=1e-4):
    for _ in range(iterations):
        value = sdf(vertices)
        grad = np.stack([(sdf(vertices + eps * e) - sdf(vertices - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
        vertices = vertices - (value / np.maximum((grad ** 2).sum(-1), 1e-8))[:, None] * grad
    return vertices


def _smooth(vertices, faces, rounds=2, amount=0.5):
    """Umbrella smoothing: evens out the surface-nets staircase before re-projection."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    degree = np.bincount(edges[:, 0], minlength=len(vertices)).astype(float)
    for _ in range(rounds):
        mean = np.zeros_like(vertices)
        np.add.at(mean, edges[:, 0], vertices[edges[:, 1]])
        vertices = vertices + amount * (mean / degree[:, None] - vertices)
    return vertices


# --------------------------------------------------------------------------------------------
# Skin weights, UVs, the body
# --------------------------------------------------------------------------------------------


def _bone_segments(part_skinning=None):
    heads, tails = [], []
    for j, name in enumerate(JOINT_NAMES):
        children = np.flatnonzero(PARENTS == j)
        tail = BIND_POSITIONS[children[0]] if len(children) else np.array(_BONE_TIPS[name])
        if name == "pelvis":
            tail = BIND_POSITIONS[JOINT["spine_01"]]
        if part_skinning is not None:  # the bone as posed for polygonising
            M = part_skinning[j]
            head, tail = M[:3, :3] @ BIND_POSITIONS[j] + M[:3, 3], M[:3, :3] @ tail + M[:3, 3]
        else:
            head = BIND_POSITIONS[j]
        heads.append(head)
        tails.append(tail)
    return np.array(heads), np.array(tails)


def skin_weights_for(vertices: np.ndarray, part_skinning: np.ndarray | None = None, influences: int = 4,
                     sharpness: float = 8.0):
    """Smooth weights from distances to the bone segments, top `influences` kept.

    w_j ~ (d_min / d_j)^sharpness: a bone twice as far as the nearest gets < 0.4 %, and where
    two bones are equally near (elbow, knee, hip) the weight blends over about one limb radius.
    """
    heads, tails = _bone_segments(part_skinning)
    axis = tails - heads
    t = np.clip(np.einsum("vjc,jc->vj", vertices[:, None] - heads, axis) / np.maximum((axis ** 2).sum(-1), 1e-12), 0, 1)
    closest = heads + t[..., None] * axis
    distance = np.maximum(np.linalg.norm(vertices[:, None] - closest, axis=-1), 1e-3)
    raw = (distance.min(axis=1, keepdims=True) / distance) ** sharpness
    order = np.argsort(-raw, axis=1, kind="stable")[:, :influences]
    weights = np.take_along_axis(raw, order, axis=1)
    weights /= weights.sum(axis=1, keepdims=True)
    return order.astype(np.int32), weights


def cylindrical_uv(vertices: np.ndarray, height: float = 1.8) -> np.ndarray:
    """u = angle around the vertical axis (seam at the back, -Z), v = height fraction."""
    u = (np.arctan2(vertices[:, 0], vertices[:, 2]) / (2 * np.pi) + 0.5) % 1.0
    v = np.clip(vertices[:, 1] / height, 0.0, 1.0)
    return np.stack([u, v], axis=1)


@dataclasses.dataclass
class Mannequin:
    vertices: np.ndarray  # (V, 3) bind pose
    faces: np.ndarray  # (F, 3) int64, outward counter-clockwise
    uv: np.ndarray  # (V, 2)
    skin_indices: np.ndarray  # (V, 4) int32
    skin_weights: np.ndarray  # (V, 4) float64
    bind_transforms: np.ndarray  # (J, 4, 4) world
    shape: BodyShape
    variant: str
    part_skinning: np.ndarray | None = None  # (J, 4, 4) how the SDF parts were moved (variant)

    joint_names = JOINT_NAMES
    parents = PARENTS

    @property
    def rest_transforms(self) -> np.ndarray:
        return skinning.local_from_world(self.bind_transforms, PARENTS)

    def sdf(self, points: np.ndarray, joints: set[str] | None = None) -> np.ndarray:
        """Signed distance of the bind-pose body (parts moved as the mesh was, for the variant).

        `joints` keeps only the parts attached to those joints."""
        return body_sdf(points, self.shape, self.part_skinning, joints=joints)

    def pose(self, local_transforms: np.ndarray) -> np.ndarray:
        """Vertices for (N, J, 4, 4) or (J, 4, 4) joint local transforms."""
        return skinning.pose_vertices(self.vertices, self.skin_indices, self.skin_weights,
                                      self.bind_transforms, PARENTS, local_transforms)

    def rig(self, local_transforms: np.ndarray | None = None) -> BodyRig:
        return BodyRig(
            rest_vertices=self.vertices, faces=self.faces, uv=self.uv,
            joint_names=np.array(JOINT_NAMES, dtype="<U32"), parents=PARENTS.copy(),
            bind_transforms=self.bind_transforms, rest_transforms=self.rest_transforms,
            skin_indices=self.skin_indices, skin_weights=self.skin_weights,
            local_transforms=local_transforms,
        )


def bind_pose_local_transforms() -> np.ndarray:
    """(J, 4, 4) local transforms of the bind pose: identity rotations, bone offsets."""
    offsets = BIND_POSITIONS - np.where(PARENTS[:, None] >= 0, BIND_POSITIONS[np.maximum(PARENTS, 0)], 0.0)
    return skinning.compose(np.broadcast_to(np.eye(3), (len(PARENTS), 3, 3)), offsets)


INTERPENETRATING = BodyShape(thigh_radius=(0.105, 0.064), upperarm_radius=(0.062, 0.046))

# The interpenetrating variant is polygonised with the legs spread (so each thigh gets its own
# inner surface) and then re-bound with the legs closed and the arms lowered, which pushes
# those surfaces through each other. Degrees about z per joint; shins are counter-rotated so
# the feet stay apart.
_SPREAD_POSE = {"thigh_l": 10.0, "thigh_r": -10.0, "calf_l": -10.0, "calf_r": 10.0}
# The forearms are turned out (35 degrees) so the hands do not hang through the hips: with the
# upper arms straight down they reached the waist and pierced a skirt's band (docs/stress.md).
_CLOSED_POSE = {"thigh_l": -8.0, "thigh_r": 8.0, "calf_l": 11.0, "calf_r": -11.0,
                "clavicle_l": -12.0, "clavicle_r": 12.0, "upperarm_l": -40.0, "upperarm_r": 40.0,
                "lowerarm_l": 35.0, "lowerarm_r": -35.0}


def _world_for(z_degrees: dict[str, float]) -> np.ndarray:
    angles = np.zeros((len(PARENTS), 3))
    for joint, degrees in z_degrees.items():
        angles[JOINT[joint], 2] = np.radians(degrees)
    local = bind_pose_local_transforms()
    local[:, :3, :3] = skinning.euler_yxz(angles)
    return skinning.world_transforms(local, PARENTS)


def make_mannequin(variant: str = "default", spacing: float = 0.0185) -> Mannequin:
    """The procedural body. variant: "default" or "interpenetrating".

    "interpenetrating" has thicker thighs and upper arms and is bound in a pose with the
    legs closed and the arms lowered, so the thighs pass through each other and the upper arms
    through the chest, as parametric body fits often do. The mesh is still closed (watertight)
    but self-intersecting. `spacing` is the polygonisation grid step: the default gives about
    14k triangles.
    """
    if variant not in ("default", "interpenetrating"):
        raise ValueError(f"unknown mannequin variant {variant!r}")
    return _make_mannequin_cached(variant, float(spacing))


@lru_cache(maxsize=4)
def _make_mannequin_cached(variant: str, spacing: float) -> Mannequin:
    default_bind = skinning.world_transforms(bind_pose_local_transforms(), PARENTS)
    shape, bind, parts = BodyShape(), default_bind, None
    if variant == "interpenetrating":
        shape, bind = INTERPENETRATING, _world_for(_SPREAD_POSE)
        parts = skinning.skinning_matrices(bind, default_bind)
    sdf = lambda p: body_sdf(p, shape, parts)  # noqa: E731
    lower = np.array([-0.78, -0.04, -0.22])
    upper = np.array([0.78, 1.80, 0.28])
    counts = np.ceil((upper - lower) / spacing).astype(int) + 1
    axes = [lower[a] + spacing * np.arange(counts[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    field = _remove_checkerboards(sdf(grid.reshape(-1, 3)).reshape(grid.shape[:3]), spacing)
    vertices, faces = surface_nets(field, lower, spacing)
    vertices = _project_to_surface(_smooth(_project_to_surface(vertices, sdf), faces, rounds=2), sdf)
    indices, weights = skin_weights_for(vertices, parts)
    uv = cylindrical_uv(vertices)
    body = Mannequin(vertices, faces.astype(np.int64), uv, indices, weights, bind, shape, variant, parts)
    if variant == "interpenetrating":
        closed = _world_for(_CLOSED_POSE)
        moved = skinning.skinning_matrices(closed, bind)
        vertices = skinning.skin_vertices(vertices, indices, weights, moved)
        body = dataclasses.replace(body, vertices=vertices, bind_transforms=closed,
                                   part_skinning=skinning.skinning_matrices(closed, default_bind))
    return body
