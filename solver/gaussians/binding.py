"""Gaussians bound to mesh triangles (GaussianAvatars).

For a Gaussian on face f with local offset t, log-scale s and rotation q:
    position = k_f R_f t + c_f,   scale = k_f exp(s),   rotation = q_f (x) q
with c_f the face centroid, R_f = [e, n x e, n] (e the unit first edge v1 - v0, n the unit
normal) and k_f the mean of the first edge's length and the triangle's height over it.
The same parameters follow any deformed copy of the mesh (skinned body, simulated garment).
The backward pass is Warp's adjoint of the one per-Gaussian kernel; it also yields gradients
for the mesh vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import warp as wp

from .params import GaussianGrads, Gaussians, sh_degree_from_coeffs


@wp.func
def face_rotation(v0: wp.vec3, v1: wp.vec3, v2: wp.vec3) -> wp.mat33:
    e = wp.normalize(v1 - v0)
    n = wp.normalize(wp.cross(v1 - v0, v2 - v0))
    b = wp.cross(n, e)
    # Columns are the face's tangent, bitangent and normal.
    return wp.mat33(e[0], b[0], n[0], e[1], b[1], n[1], e[2], b[2], n[2])


@wp.func
def face_scale(v0: wp.vec3, v1: wp.vec3, v2: wp.vec3) -> float:
    edge = wp.max(wp.length(v1 - v0), 1.0e-12)
    height = wp.length(wp.cross(v1 - v0, v2 - v0)) / edge
    return 0.5 * (edge + height)


@wp.func
def quat_mul_wxyz(a: wp.vec4, b: wp.vec4) -> wp.vec4:
    av = wp.vec3(a[1], a[2], a[3])
    bv = wp.vec3(b[1], b[2], b[3])
    v = a[0] * bv + b[0] * av + wp.cross(av, bv)
    return wp.vec4(a[0] * b[0] - wp.dot(av, bv), v[0], v[1], v[2])


@wp.func
def vertex(vertices: wp.array2d(dtype=float), i: int) -> wp.vec3:
    return wp.vec3(vertices[i, 0], vertices[i, 1], vertices[i, 2])


@wp.kernel
def bind_to_faces(
    vertices: wp.array2d(dtype=float),
    faces: wp.array2d(dtype=int),
    face_ids: wp.array(dtype=int),
    offsets: wp.array2d(dtype=float),
    local_log_scales: wp.array2d(dtype=float),
    local_quats: wp.array2d(dtype=float),
    means: wp.array2d(dtype=float),
    log_scales: wp.array2d(dtype=float),
    quats: wp.array2d(dtype=float),
):
    i = wp.tid()
    f = face_ids[i]
    v0 = vertex(vertices, faces[f, 0])
    v1 = vertex(vertices, faces[f, 1])
    v2 = vertex(vertices, faces[f, 2])
    rot = face_rotation(v0, v1, v2)
    k = face_scale(v0, v1, v2)
    centroid = (v0 + v1 + v2) / 3.0
    p = k * (rot * wp.vec3(offsets[i, 0], offsets[i, 1], offsets[i, 2])) + centroid
    log_k = wp.log(k)
    qf = wp.quat_from_matrix(rot)  # Warp order x, y, z, w
    q = quat_mul_wxyz(wp.vec4(qf[3], qf[0], qf[1], qf[2]), wp.vec4(local_quats[i, 0], local_quats[i, 1], local_quats[i, 2], local_quats[i, 3]))
    for j in range(3):
        means[i, j] = p[j]
        log_scales[i, j] = local_log_scales[i, j] + log_k
    for j in range(4):
        quats[i, j] = q[j]


@dataclass
class BoundGaussians:
    """Per-Gaussian parameters in face-local form: ``face_ids`` (N,) int32, ``offsets`` t (N,3),
    ``log_scales`` s (N,3), ``quats`` q (N,4) w,x,y,z, ``opacity_logits`` (N,), ``sh`` (N,K,3)."""

    face_ids: wp.array
    offsets: wp.array
    log_scales: wp.array
    quats: wp.array
    opacity_logits: wp.array
    sh: wp.array

    @property
    def count(self) -> int:
        return self.face_ids.shape[0]

    @property
    def device(self):
        return self.offsets.device

    def arrays(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def numpy(self) -> dict:
        return {name: a.numpy() for name, a in self.arrays().items()}

    def trainable(self) -> dict:
        """The float parameter arrays (everything but ``face_ids``), e.g. for :class:`Adam`."""
        return {name: a for name, a in self.arrays().items() if name != "face_ids"}

    @staticmethod
    def from_numpy(face_ids, offsets, log_scales, quats, opacity_logits, sh, device=None) -> "BoundGaussians":
        face_ids = np.asarray(face_ids, dtype=np.int32).reshape(-1)
        n = face_ids.shape[0]
        sh = np.asarray(sh, dtype=np.float32).reshape(n, -1, 3)
        sh_degree_from_coeffs(sh.shape[1])

        def arr(a, shape):
            return wp.array(np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(shape)), dtype=float, device=device)

        return BoundGaussians(
            face_ids=wp.array(face_ids, dtype=int, device=device),
            offsets=arr(offsets, (n, 3)),
            log_scales=arr(log_scales, (n, 3)),
            quats=arr(quats, (n, 4)),
            opacity_logits=arr(opacity_logits, (n,)),
            sh=arr(sh, sh.shape),
        )

    @staticmethod
    def on_faces(num_faces: int, per_face: int = 1, sh_degree: int = 0, rgb=(0.5, 0.5, 0.5),
                 log_scale: float = -1.0, opacity_logit: float = 0.0, seed: int = 0,
                 device=None) -> "BoundGaussians":
        """``per_face`` Gaussians on every face, identity rotation, flat colour: a starting point
        for fitting with at least one Gaussian on each face. The first sits at the centroid; the
        others are jittered in the face plane (seeded) so they do not stay identical in training."""
        n = num_faces * per_face
        offsets = np.zeros((num_faces, per_face, 3))
        if per_face > 1:
            offsets[:, 1:, :2] = np.random.default_rng(seed).normal(scale=0.15, size=(num_faces, per_face - 1, 2))
        sh = np.zeros((n, (sh_degree + 1) ** 2, 3))
        sh[:, 0] = (np.asarray(rgb, dtype=np.float64) - 0.5) / 0.28209479177387814
        quats = np.zeros((n, 4))
        quats[:, 0] = 1.0
        return BoundGaussians.from_numpy(
            face_ids=np.repeat(np.arange(num_faces), per_face), offsets=offsets.reshape(n, 3),
            log_scales=np.full((n, 3), log_scale), quats=quats, opacity_logits=np.full(n, opacity_logit), sh=sh,
            device=device,
        )


@dataclass
class BoundGrads:
    """Gradients of :class:`BoundGaussians`' float parameters, plus ``vertices`` (V,3)."""

    offsets: wp.array
    log_scales: wp.array
    quats: wp.array
    opacity_logits: wp.array
    sh: wp.array
    vertices: wp.array

    def numpy(self) -> dict:
        return {f.name: getattr(self, f.name).numpy() for f in fields(self)}


def _mesh_arrays(vertices, faces, device):
    if not isinstance(vertices, wp.array):
        vertices = wp.array(np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1, 3)), dtype=float, device=device)
    if not isinstance(faces, wp.array):
        faces = wp.array(np.ascontiguousarray(np.asarray(faces, dtype=np.int32).reshape(-1, 3)), dtype=int, device=device)
    return vertices, faces


def bind_to_mesh(bound: BoundGaussians, vertices, faces) -> Gaussians:
    """World-space Gaussians of ``bound`` on the mesh (``vertices`` (V,3), ``faces`` (F,3))."""
    device = bound.device
    vertices, faces = _mesh_arrays(vertices, faces, device)
    n = bound.count
    out = Gaussians(
        means=wp.zeros((n, 3), dtype=float, device=device),
        quats=wp.zeros((n, 4), dtype=float, device=device),
        log_scales=wp.zeros((n, 3), dtype=float, device=device),
        opacity_logits=bound.opacity_logits,
        sh=bound.sh,
    )
    if n > 0:
        wp.launch(
            bind_to_faces, n,
            inputs=[vertices, faces, bound.face_ids, bound.offsets, bound.log_scales, bound.quats],
            outputs=[out.means, out.log_scales, out.quats], device=device,
        )
    return out


def bind_to_mesh_backward(bound: BoundGaussians, vertices, faces, grads: GaussianGrads) -> BoundGrads:
    """Chain world-space gradients (from :func:`render_backward`) to the face-local parameters."""
    device = bound.device
    vertices, faces = _mesh_arrays(vertices, faces, device)
    n = bound.count
    out = BoundGrads(
        offsets=wp.zeros_like(bound.offsets), log_scales=wp.zeros_like(bound.log_scales),
        quats=wp.zeros_like(bound.quats), opacity_logits=wp.clone(grads.opacity_logits), sh=wp.clone(grads.sh),
        vertices=wp.zeros(vertices.shape, dtype=float, device=device),
    )
    if n > 0:
        wp.launch(
            bind_to_faces, n,
            inputs=[vertices, faces, bound.face_ids, bound.offsets, bound.log_scales, bound.quats],
            outputs=[wp.zeros((n, 3), dtype=float, device=device), wp.zeros((n, 3), dtype=float, device=device),
                     wp.zeros((n, 4), dtype=float, device=device)],
            adj_inputs=[out.vertices, None, None, out.offsets, out.log_scales, out.quats],
            adj_outputs=[grads.means, grads.log_scales, grads.quats],
            adjoint=True, device=device,
        )
    return out
