"""Procedural garments on the mannequin: flared skirt, long dress, open coat.

Each garment is a grid of rows (heights) x columns (angles around the body's vertical axis),
shrink-wrapped onto the body: along each horizontal ray, the vertex sits where the body's
signed distance first reaches a clearance (from outside), or further out where the cloth
hangs in a drape cone from what it rests on above (hips, chest, shoulders). So the garment never starts inside the body.

The attachment band (waistband, bust band, shoulders/collar) is the top rows; each of its
vertices is bound to the closest body triangle (barycentric coords + an offset along the
triangle's normal) and moved exactly onto that binding, so `Attachment.positions(body)`
reproduces it for any pose.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .format import Attachment
from .mannequin import ARM_JOINTS, JOINT_NAMES, Mannequin

GARMENTS = ("skirt", "dress", "coat")


@dataclasses.dataclass
class Garment:
    kind: str
    vertices: np.ndarray  # (V, 3) rest shape, draped on the body's bind pose
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray  # (V, 2)
    attachment: Attachment
    params: dict


@dataclasses.dataclass(frozen=True)
class _Spec:
    top: float  # height of the top row (m)
    hem: float  # height of the bottom row (m)
    columns: int  # at resolution 1
    rows: int
    drape_degrees: float  # half-angle of the cone the cloth falls in from where it rests
    band_rows: int = 2
    opening_degrees: float = 0.0  # open front (coat): total angle left open
    armholes: bool = False


SPECS = {
    # knee-length circle-ish skirt from the natural waist
    "skirt": _Spec(top=1.06, hem=0.50, columns=96, rows=30, drape_degrees=24),
    # strapless long dress from under the arms to the ankles, A-line below the hips
    "dress": _Spec(top=1.25, hem=0.12, columns=96, rows=64, drape_degrees=9),
    # sleeveless open coat over the shoulders down to above the knee, open at the front
    "coat": _Spec(top=1.475, hem=0.55, columns=100, rows=66, drape_degrees=6,
                  band_rows=2, opening_degrees=36, armholes=True),
}

BAND_CLEARANCE = 0.004  # the band sits snug on the body
CLEARANCE = 0.012  # elsewhere a little air between cloth and skin
MIN_CLEARANCE = 0.002  # no vertex, edge midpoint or face centre closer to the body than this
_SHOULDER_HEIGHT = 1.43  # above this the coat passes over the arm roots instead of a hole


def make_garment(kind: str, body: Mannequin, resolution: float = 1.0) -> Garment:
    """A garment rest shape on the body's bind pose.

    resolution scales the grid in both directions: 1.0 gives ~2.9k (skirt), ~6.1k (dress),
    ~5.9k (coat) vertices; 0.25 gives a few hundred for fast tests.
    """
    if kind not in SPECS:
        raise ValueError(f"unknown garment {kind!r}; known: {', '.join(GARMENTS)}")
    spec = SPECS[kind]
    columns = max(12, int(round(spec.columns * resolution)))
    rows = max(6, int(round(spec.rows * resolution)))
    heights = np.linspace(spec.top, spec.hem, rows)
    if spec.opening_degrees:
        half = np.radians(spec.opening_degrees) / 2
        angles = np.linspace(half, 2 * np.pi - half, columns)  # open sheet: both edges exist
    else:
        angles = np.arange(columns) * (2 * np.pi / columns)  # closed tube: last column wraps to 0
    theta, height = np.meshgrid(angles, heights)  # (rows, columns)
    direction = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
    clearance = np.where(np.arange(rows)[:, None] < spec.band_rows, BAND_CLEARANCE, CLEARANCE) * np.ones_like(theta)

    torso_and_legs = set(JOINT_NAMES) - ARM_JOINTS
    axis = np.array([0.0, 0.0, -0.01])
    origin = np.stack([np.full_like(theta, axis[0]), height, np.full_like(theta, axis[2])], -1)
    radius = _shrink_wrap(lambda p: body.sdf(p, torso_and_legs), origin, direction, clearance)
    if spec.armholes:
        # Over the shoulders the coat wraps the whole body (arm roots included).
        over = height > _SHOULDER_HEIGHT
        radius[over] = _shrink_wrap(body.sdf, origin[over], direction[over], clearance[over])
    # Cloth hangs from what it rests on: going down a column, the radius never shrinks faster
    # than the drape cone allows, so the skirt falls from the hips instead of hugging the legs.
    slope = np.tan(np.radians(spec.drape_degrees)) * (heights[0] - heights[1])
    for row in range(spec.band_rows, rows):  # the band itself stays snug
        radius[row] = np.maximum(radius[row], radius[row - 1] + slope)
    vertices = (origin + radius[..., None] * direction).reshape(-1, 3)

    faces = _grid_faces(rows, columns, wrap=not spec.opening_degrees)
    arc = _arc_length_down(vertices.reshape(rows, columns, 3))
    if spec.opening_degrees:
        u = (theta - angles[0]) / (angles[-1] - angles[0])
        uv = np.stack([u, 1.0 - arc / arc.max()], -1).reshape(-1, 2)
    else:
        # The pattern of a flared tube is an annulus: this UV layout has no seam.
        ring = 0.12 + 0.36 * arc / arc.max()
        uv = np.stack([0.5 + ring * np.sin(theta), 0.5 + ring * np.cos(theta)], -1).reshape(-1, 2)
    band = np.zeros((rows, columns), bool)
    band[: spec.band_rows] = True
    band = band.reshape(-1)
    if spec.armholes:
        arms = body.sdf(vertices, ARM_JOINTS)
        hole = (arms < CLEARANCE * 1.5) & (height.reshape(-1) <= _SHOULDER_HEIGHT)
        vertices, faces, uv, band = _remove_vertices(vertices, faces, uv, band, hole)

    vertices = _push_out(vertices, faces, body.sdf, MIN_CLEARANCE)
    attachment, vertices = _bind_band(vertices, np.flatnonzero(band), body)
    params = dict(dataclasses.asdict(spec), kind=kind, resolution=resolution, rows=rows, columns=columns,
                  clearance=CLEARANCE, band_clearance=BAND_CLEARANCE)
    return Garment(kind, vertices, faces, uv, attachment, params)


def _shrink_wrap(sdf, origin, direction, clearance, r_max=0.5, step=0.006):
    """Largest radius along each ray (from outside in) where sdf <= clearance; 0 if none."""
    steps = np.arange(r_max, 0.0, -step)
    flat_o, flat_d = origin.reshape(-1, 3), direction.reshape(-1, 3)
    flat_c = clearance.reshape(-1)
    samples = flat_o[:, None] + steps[None, :, None] * flat_d[:, None]
    values = sdf(samples.reshape(-1, 3)).reshape(len(flat_o), len(steps))
    close = values <= flat_c[:, None]
    has_hit = close.any(axis=1)
    first = np.argmax(close, axis=1)
    # Bisect between the last outside sample and the first close one for a precise radius.
    hi = np.where(has_hit, steps[np.maximum(first - 1, 0)], 0.0)
    lo = np.where(has_hit, steps[first], 0.0)
    for _ in range(7):  # 6 mm / 2^7 < 0.05 mm
        mid = 0.5 * (hi + lo)
        value = sdf(flat_o + mid[:, None] * flat_d)
        inside = value <= flat_c
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return np.where(has_hit, hi, 0.0).reshape(origin.shape[:-1])


def _push_out(vertices, faces, sdf, target, rounds=8, eps=1e-4):
    """Move vertices away from the body until face centres and edge midpoints clear it.

    Rays are horizontal, so where the body surface is nearly horizontal (shoulder tops) two
    vertices a row apart can be at quite different radii and the face between them can cut
    the convex shoulder; this moves those few faces' vertices along the distance gradient.
    """
    vertices = vertices.copy()
    weights = np.array([[1 / 3, 1 / 3, 1 / 3], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5]])
    for _ in range(rounds):
        points = np.einsum("sk,fkd->fsd", weights, vertices[faces])  # (F, 4, 3)
        deficit = target - sdf(points.reshape(-1, 3)).reshape(len(faces), 4).min(axis=1)
        short = deficit > 0
        if not short.any():
            break
        push = np.zeros(len(vertices))
        np.maximum.at(push, faces[short].ravel(), np.repeat(deficit[short], 3) + 2e-4)
        moving = np.flatnonzero(push)
        p = vertices[moving]
        gradient = np.stack([(sdf(p + eps * e) - sdf(p - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
        gradient /= np.maximum(np.linalg.norm(gradient, axis=1, keepdims=True), 1e-12)
        vertices[moving] += push[moving, None] * gradient
    return vertices


def _grid_faces(rows, columns, wrap):
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(columns if wrap else columns - 1), indexing="ij")
    a = r * columns + c
    b = r * columns + (c + 1) % columns
    d = (r + 1) * columns + c
    e = (r + 1) * columns + (c + 1) % columns
    # Counter-clockwise seen from outside (normal pointing away from the body).
    return np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3), np.stack([b, d, e], -1).reshape(-1, 3)]).astype(np.int64)


def _arc_length_down(grid):
    steps = np.linalg.norm(np.diff(grid, axis=0), axis=-1)
    return np.concatenate([np.zeros((1, grid.shape[1])), np.cumsum(steps, axis=0)])


def _remove_vertices(vertices, faces, uv, band, remove):
    keep_face = ~remove[faces].any(axis=1)
    faces = faces[keep_face]
    # Keep only the largest connected piece (a hole can cut off a sliver).
    n = len(vertices)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    used = np.zeros(n, bool)
    used[faces.ravel()] = True
    biggest = np.bincount(label[used]).argmax()
    keep = used & (label == biggest)
    faces = faces[keep[faces].all(axis=1)]
    remap = np.full(n, -1, np.int64)
    remap[keep] = np.arange(keep.sum())
    return vertices[keep], remap[faces], uv[keep], band[keep]


def closest_points_on_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, candidates: int = 24):
    """(face id, barycentric (P, 3), closest point (P, 3)) of each point on a triangle mesh.

    Candidate faces come from a k-d tree on face centroids; for the garment bands (within a
    few mm of a dense body mesh) the true closest face is always among the nearest few.
    """
    triangles = vertices[faces]
    tree = cKDTree(triangles.mean(axis=1))
    _, candidate = tree.query(points, k=min(candidates, len(faces)))
    tri = triangles[candidate]  # (P, C, 3, 3)
    bary = _closest_barycentric(np.repeat(points[:, None], candidate.shape[1], 1), tri)
    closest = np.einsum("pck,pckd->pcd", bary, tri)
    distance = np.linalg.norm(closest - points[:, None], axis=-1)
    best = np.argmin(distance, axis=1)
    rows = np.arange(len(points))
    return candidate[rows, best], bary[rows, best], closest[rows, best]


def _closest_barycentric(p, tri):
    """Barycentric coords of the closest point on each triangle (Ericson, Real-Time Collision
    Detection 5.1.5), vectorised over leading axes."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    eps = 1e-30
    # interior
    denom = va + vb + vc
    v_in, w_in = vb / np.where(np.abs(denom) > eps, denom, eps), vc / np.where(np.abs(denom) > eps, denom, eps)
    out = np.stack([1 - v_in - w_in, v_in, w_in], -1)

    def put(mask, values):
        nonlocal out
        out = np.where(mask[..., None], values, out)

    z, o = np.zeros_like(d1), np.ones_like(d1)
    # Voronoi regions in reverse order of Ericson's tests, so the earlier tests win.
    t_bc = (d4 - d3) / np.maximum((d4 - d3) + (d5 - d6), eps)
    put((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([z, 1 - t_bc, t_bc], -1))
    t_ac = d2 / np.maximum(d2 - d6, eps)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, z, t_ac], -1))
    put((d6 >= 0) & (d5 <= d6), np.stack([z, z, o], -1))
    t_ab = d1 / np.maximum(d1 - d3, eps)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, z], -1))
    put((d3 >= 0) & (d4 <= d3), np.stack([z, o, z], -1))
    put((d1 <= 0) & (d2 <= 0), np.stack([o, z, z], -1))
    return out


def _projection_barycentric(p, tri):
    """Barycentric coords of p projected on each triangle's plane (may be outside [0, 1])."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(-1), (v0 * v1).sum(-1), (v1 * v1).sum(-1)
    d20, d21 = (v2 * v0).sum(-1), (v2 * v1).sum(-1)
    denom = np.maximum(d00 * d11 - d01 * d01, 1e-30)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    return np.stack([1 - v - w, v, w], -1)


def bind_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, candidates: int = 24):
    """Bind points off a mesh surface to (face, barycentric, normal offset).

    Prefers the nearest face whose plane contains the point's perpendicular foot, so that
    foot + offset * normal reproduces the point exactly; over convex edges (no such face
    nearby) it falls back to the closest point, and the point moves onto its binding.
    """
    triangles = vertices[faces]
    tree = cKDTree(triangles.mean(axis=1))
    _, candidate = tree.query(points, k=min(candidates, len(faces)))
    tri = triangles[candidate]  # (P, C, 3, 3)
    normal = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-30)
    plane_distance = ((points[:, None] - tri[..., 0, :]) * normal).sum(-1)
    projected = _projection_barycentric(points[:, None], tri)
    contains = (projected >= -1e-9).all(-1) & (plane_distance > -1e-6)
    face, closest_bary, closest = closest_points_on_mesh(points, vertices, faces, candidates)
    closest_distance = np.linalg.norm(points - closest, axis=1)
    score = np.where(contains & (plane_distance < closest_distance[:, None] + 0.01), plane_distance, np.inf)
    best = np.argmin(score, axis=1)
    rows = np.arange(len(points))
    use_plane = np.isfinite(score[rows, best])
    face = np.where(use_plane, candidate[rows, best], face)
    bary = np.where(use_plane[:, None], np.clip(projected[rows, best], 0, 1), closest_bary)
    bary /= bary.sum(axis=1, keepdims=True)
    tri = vertices[faces[face]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    foot = np.einsum("pk,pkd->pd", bary, tri)
    offset = ((points - foot) * n).sum(-1)
    return face, bary, offset


def _bind_band(vertices, band_ids, body: Mannequin):
    face, bary, offset = bind_to_surface(vertices[band_ids], body.vertices, body.faces)
    attachment = Attachment(band_ids.astype(np.int64), face.astype(np.int64), bary, offset)
    vertices = vertices.copy()
    # Snap onto the binding (a no-op up to rounding except over convex edges), so the
    # attachment reproduces the rest shape exactly.
    vertices[band_ids] = attachment.positions(body.vertices, body.faces)
    return attachment, vertices


def garment_skin_weights(garment: Garment, body: Mannequin, influences: int = 4):
    """Skin weights for the garment taken from the closest body point (barycentric blend).

    Only a kinematic stand-in (the garment glued to the body, e.g. for previews, tests, or a
    simulator's initial guess); tracked garment frames must come from a cloth simulation.
    """
    face, bary, _ = closest_points_on_mesh(garment.vertices, body.vertices, body.faces)
    corner_vertices = body.faces[face]  # (V, 3)
    joints = body.skin_indices[corner_vertices].reshape(len(face), -1)  # (V, 3K)
    weights = (body.skin_weights[corner_vertices] * bary[..., None]).reshape(len(face), -1)
    dense = np.zeros((len(face), len(JOINT_NAMES)))
    np.add.at(dense, (np.repeat(np.arange(len(face)), joints.shape[1]), joints.ravel()), weights.ravel())
    order = np.argsort(-dense, axis=1, kind="stable")[:, :influences]
    top = np.take_along_axis(dense, order, axis=1)
    return order.astype(np.int32), top / top.sum(axis=1, keepdims=True)
