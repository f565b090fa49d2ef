"""Model (static data), State (per-step particle data) and Control (body input) of the cloth MPM.

Everything is batched: B instances of one garment topology with per-instance materials and rest
shapes. Particle arrays are flat, instance-major: vertex p of instance b is b*V + p. Material
constants are stored per element (B*T) and masses per vertex (B*V), so one instance may be made
of several garments with their own materials (`PartMaterials`: a top and a skirt on one grid).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from .material import GarmentMaterial, PartMaterials, as_material_list, scale_rest_shape

# Triangles whose quality (shortest altitude / longest edge) is below this get their stress
# volume scaled by (q/q_ref)^2: a sliver's stiffness grows like 1/q, so it would dictate dt.
SLIVER_QUALITY_REF = 0.2


@dataclasses.dataclass
class Model:
    device: str
    n_instances: int
    n_verts: int
    n_tris: int
    faces: wp.array  # (T,) vec3i
    rest_inv: wp.array  # (B*T,) mat33: inverse of R0 from QR of [D1 D2 n]
    elem_volume: wp.array  # (B*T,) stress volume: area*h/4, softened on slivers
    vertex_mass: wp.array  # (B*V,) rho * sum of a quarter of incident triangle volumes
    elem_mass: wp.array  # (B*T,) rho * area * h / 4 (used only with SolverConfig.element_momentum)
    # per element (B*T): the material of the element's part
    mu: wp.array
    lam: wp.array
    gamma: wp.array
    kappa: wp.array
    friction: wp.array  # c_f = tan(friction angle)
    body_friction: wp.array  # per instance (B,): the collider acts on shared grid nodes
    isotropic: wp.array  # per element (B*T,) int
    att_vertex: wp.array
    att_tri: wp.array
    att_bary: wp.array
    att_offset: wp.array
    vertex_att: wp.array  # (V,) int: index into the att_* arrays, -1 for a free vertex
    n_att: int
    body_faces: wp.array
    n_body_faces: int
    gravity: tuple
    materials: list
    # host copies used by checks and step-size control
    faces_np: np.ndarray
    body_faces_np: np.ndarray
    att_vertex_np: np.ndarray
    edges_np: np.ndarray  # (E, 2) unique edges
    rest_edge_len: np.ndarray  # (B, E)
    rest_vertices: np.ndarray  # (B, V, 3)
    edge_scale: float  # median rest edge length (m), elastic CFL length
    inactive_tris: int
    tri_part: np.ndarray | None = None  # (B, T) part (garment) of every triangle; 0 for one garment
    vertex_part: np.ndarray | None = None  # (B, V) part of every vertex

    def wave_speed(self) -> float:
        return max(m.wave_speed() for m in self.materials)

    def membrane_wave_speed(self) -> float:
        return max(m.membrane_wave_speed() for m in self.materials)

    def normal_wave_speed(self) -> float:
        return max(m.normal_wave_speed() for m in self.materials)


@dataclasses.dataclass
class State:
    x: wp.array  # (B*V,) vertex positions
    v: wp.array  # (B*V,) vertex velocities
    affine: wp.array  # (B*V,) APIC C
    elem_x: wp.array  # (B*T,) element particle positions
    elem_v: wp.array
    d3: wp.array  # (B*T,) advected material normal direction

    def assign(self, other: "State"):
        for f in dataclasses.fields(self):
            wp.copy(getattr(self, f.name), getattr(other, f.name))


@dataclasses.dataclass
class Control:
    body_x: wp.array  # (Vb,) body vertex positions at the start of the step
    body_v: wp.array  # (Vb,) body vertex velocities (constant within a frame)
    sample_face: wp.array  # (S,) collider sample points: face id
    sample_bary: wp.array  # (S,) and barycentrics
    n_samples: int = 0
    # merged samples (collider.merge_samples): sample s stands for the faces
    # group_faces[group_start[s]:group_start[s+1]]; None = one face per sample
    group_start: wp.array | None = None
    group_faces: wp.array | None = None
    # merged samples are read through active[:n_active[0]] (collider.BodySamples)
    active: wp.array | None = None
    n_active: wp.array | None = None
    sample_capacity: int = 0  # launch width of the merged splat on CUDA (the whole set)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def _rest_frames(rest: np.ndarray, faces: np.ndarray, thickness):
    """Per-triangle R0^-1, area, quality for one rest shape; thickness: a float or (T,) per triangle."""
    x0, x1, x2 = rest[faces[:, 0]], rest[faces[:, 1]], rest[faces[:, 2]]
    d1, d2 = x1 - x0, x2 - x0
    cross = np.cross(d1, d2)
    area2 = np.linalg.norm(cross, axis=1)
    area = 0.5 * area2
    longest = np.max(np.stack([np.linalg.norm(d1, axis=1), np.linalg.norm(d2, axis=1), np.linalg.norm(x2 - x1, axis=1)]), axis=0)
    scale = max(float(np.median(longest)) if longest.size else 1.0, 1e-12)
    quality = np.where(longest > 0, area2 / np.maximum(longest, 1e-30) ** 2, 0.0)
    ok = area2 > 1e-10 * scale * scale
    r11 = np.linalg.norm(d1, axis=1)
    q1 = d1 / np.maximum(r11, 1e-30)[:, None]
    r12 = np.einsum("ij,ij->i", q1, d2)
    r22 = np.linalg.norm(d2 - r12[:, None] * q1, axis=1)
    r0 = np.zeros((faces.shape[0], 3, 3))
    r0[:, 0, 0], r0[:, 0, 1], r0[:, 1, 1], r0[:, 2, 2] = r11, r12, r22, 1.0
    rinv = np.tile(np.eye(3), (faces.shape[0], 1, 1))
    rinv[ok] = np.linalg.inv(r0[ok])
    soft = np.minimum(1.0, (quality / SLIVER_QUALITY_REF) ** 2)
    vol = np.where(ok, 0.25 * area * thickness * soft, 0.0)
    return rinv, area, vol, ok


_ELEMENT_PARAMS = {
    "mu": lambda m: m.lame[0],
    "lam": lambda m: m.lame[1],
    "gamma": lambda m: m.shear_stiffness,
    "kappa": lambda m: m.normal_stiffness,
    "friction": lambda m: m.friction_coefficient,
    "isotropic": lambda m: int(m.isotropic),
}


def _instance_parts(m, n_tris: int):
    """(part materials, (T,) part of every triangle) of one instance's material entry."""
    if isinstance(m, PartMaterials):
        if m.tri_part.size != n_tris:
            raise ValueError(f"PartMaterials.tri_part has {m.tri_part.size} entries for {n_tris} triangles")
        return m.materials, m.tri_part.astype(np.int64)
    return (m,), np.zeros(n_tris, np.int64)


def _vertex_parts(faces: np.ndarray, tri_part: np.ndarray, n_verts: int, n_parts: int) -> np.ndarray:
    """(V,) part of every vertex; a vertex shared by triangles of two parts is an error (the parts
    are separate garments), one on no triangle belongs to part 0."""
    vp = np.zeros(n_verts, np.int64)
    if n_parts == 1 or faces.size == 0:
        return vp
    lo = np.full(n_verts, n_parts, np.int64)
    hi = np.full(n_verts, -1, np.int64)
    per_corner = np.repeat(tri_part, 3)
    np.minimum.at(lo, faces.reshape(-1), per_corner)
    np.maximum.at(hi, faces.reshape(-1), per_corner)
    shared = np.nonzero((hi >= 0) & (lo != hi))[0]
    if shared.size:
        raise ValueError(f"{shared.size} vertices (first: {int(shared[0])}) belong to triangles of two parts; "
                         "the garments of one instance must not share vertices")
    used = hi >= 0
    vp[used] = hi[used]
    return vp


def _scaled_rest(rest: np.ndarray, att_v: np.ndarray, parts, vertex_part: np.ndarray) -> np.ndarray:
    """Rest shape of one instance: each part's Y scaled by its rest_shape_alpha about its own
    attachment height (DESIGN: Y' = y_a + alpha (Y - y_a))."""
    if len(parts) == 1:
        return scale_rest_shape(rest, att_v, parts[0].rest_shape_alpha)
    out = np.array(rest, dtype=np.float64, copy=True)
    for p, pm in enumerate(parts):
        sel = np.nonzero(vertex_part == p)[0]
        if sel.size == 0:
            continue
        local = np.full(rest.shape[0], -1, np.int64)
        local[sel] = np.arange(sel.size)
        att_local = local[att_v]
        out[sel] = scale_rest_shape(rest[sel], att_local[att_local >= 0], pm.rest_shape_alpha)
    return out


def build_model(
    rest_vertices,
    faces,
    materials,
    attachment=None,
    body_faces=None,
    device: str = "cpu",
    gravity=(0.0, -9.81, 0.0),
) -> Model:
    """Static data for B = len(materials) instances; rest shape per instance from its alpha.

    An entry of `materials` is a GarmentMaterial or a PartMaterials (several garments of this
    mesh in one instance, each triangle with its part's material: solver.mpm.multi_garment)."""
    mats = as_material_list(materials)
    rest = np.asarray(rest_vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    if rest.ndim != 2 or rest.shape[1] != 3 or not np.all(np.isfinite(rest)):
        raise ValueError("rest_vertices must be a finite (V, 3) array")
    if faces.size and (faces.min() < 0 or faces.max() >= rest.shape[0]):
        raise ValueError("faces index outside rest_vertices")
    n_v, n_t, n_b = rest.shape[0], faces.shape[0], len(mats)
    if attachment is None:
        att_v = np.zeros(0, np.int32)
        att_t = np.zeros(0, np.int32)
        att_b = np.zeros((0, 3), np.float32)
        att_o = np.zeros(0, np.float32)
    else:
        att_v = np.asarray(attachment[0], dtype=np.int32).reshape(-1)
        att_t = np.asarray(attachment[1], dtype=np.int32).reshape(-1)
        att_b = np.asarray(attachment[2], dtype=np.float32).reshape(-1, 3)
        # optional 4th entry: offsets along the body triangle's normal [m]
        att_o = (np.asarray(attachment[3], dtype=np.float32).reshape(-1) if len(attachment) > 3
                 else np.zeros(att_v.size, np.float32))
        if not (att_v.size == att_t.size == att_b.shape[0] == att_o.size):
            raise ValueError("attachment arrays must have one entry per attached vertex")
    body_faces = np.zeros((0, 3), np.int32) if body_faces is None else np.asarray(body_faces, dtype=np.int32).reshape(-1, 3)
    if att_t.size and (body_faces.shape[0] == 0 or att_t.max() >= body_faces.shape[0]):
        raise ValueError("attachment refers to a body triangle that does not exist")
    if att_v.size and (att_v.min() < 0 or att_v.max() >= n_v):
        raise ValueError("attachment refers to a garment vertex that does not exist")
    vertex_att = np.full(n_v, -1, np.int32)  # per garment vertex: its attachment entry, -1 = free
    vertex_att[att_v] = np.arange(att_v.size, dtype=np.int32)

    rinv_all, vol_all, mass_all, emass_all, rest_all, edge_len_all = [], [], [], [], [], []
    param_all = {k: [] for k in ("mu", "lam", "gamma", "kappa", "friction", "isotropic")}
    tri_part_all, vertex_part_all = [], []
    edges = unique_edges(faces) if n_t else np.zeros((0, 2), np.int64)
    inactive = 0
    for m in mats:
        parts, tri_part = _instance_parts(m, n_t)
        vertex_part = _vertex_parts(faces, tri_part, n_v, len(parts))
        r = _scaled_rest(rest, att_v, parts, vertex_part)
        h = np.array([pm.thickness for pm in parts])[tri_part]
        rho = np.array([pm.density for pm in parts])[tri_part]
        rinv, area, vol, ok = _rest_frames(r, faces, h)
        inactive = max(inactive, int((~ok).sum()))
        vmass = np.zeros(n_v)
        np.add.at(vmass, faces.reshape(-1), np.repeat(0.25 * area * h * rho, 3))
        rinv_all.append(rinv)
        emass_all.append(0.25 * area * h * rho)
        vol_all.append(vol)
        mass_all.append(vmass)
        rest_all.append(r)
        edge_len_all.append(np.linalg.norm(r[edges[:, 0]] - r[edges[:, 1]], axis=1))
        for key, fn in _ELEMENT_PARAMS.items():
            param_all[key].append(np.array([fn(pm) for pm in parts])[tri_part])
        tri_part_all.append(tri_part)
        vertex_part_all.append(vertex_part)
    edge_scale = float(np.median(edge_len_all[0])) if edges.size else 1.0

    def arr(a, dtype):
        return wp.array(np.ascontiguousarray(a), dtype=dtype, device=device)

    def per_inst(fn, dtype=float):
        return wp.array(np.array([fn(m) for m in mats]), dtype=dtype, device=device)

    def per_elem(key, dtype=float):
        return wp.array(np.concatenate(param_all[key]) if n_t else np.zeros(0), dtype=dtype, device=device)

    return Model(
        device=device,
        n_instances=n_b,
        n_verts=n_v,
        n_tris=n_t,
        faces=arr(faces, wp.vec3i),
        rest_inv=arr(np.concatenate(rinv_all).astype(np.float32), wp.mat33),
        elem_volume=arr(np.concatenate(vol_all).astype(np.float32), float),
        vertex_mass=arr(np.concatenate(mass_all).astype(np.float32), float),
        elem_mass=arr(np.concatenate(emass_all).astype(np.float32), float),
        mu=per_elem("mu"),
        lam=per_elem("lam"),
        gamma=per_elem("gamma"),
        kappa=per_elem("kappa"),
        friction=per_elem("friction"),
        body_friction=per_inst(lambda m: m.body_friction),
        isotropic=per_elem("isotropic", int),
        att_vertex=arr(att_v, int),
        att_tri=arr(att_t, int),
        att_bary=arr(att_b, wp.vec3),
        att_offset=arr(att_o, float),
        vertex_att=arr(vertex_att, int),
        n_att=int(att_v.size),
        body_faces=arr(body_faces, wp.vec3i),
        n_body_faces=int(body_faces.shape[0]),
        gravity=tuple(float(g) for g in gravity),
        materials=mats,
        faces_np=faces,
        body_faces_np=body_faces,
        att_vertex_np=att_v,
        edges_np=edges,
        rest_edge_len=np.stack(edge_len_all) if edges.size else np.zeros((n_b, 0)),
        rest_vertices=np.stack(rest_all),
        edge_scale=edge_scale,
        inactive_tris=inactive,
        tri_part=np.stack(tri_part_all),
        vertex_part=np.stack(vertex_part_all),
    )


def initial_state(model: Model, vertices, velocities=None) -> State:
    """State at rest at `vertices` (V,3) or (B,V,3); d3 = unit normal of that configuration."""
    b, n_v, n_t, dev = model.n_instances, model.n_verts, model.n_tris, model.device
    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim == 2:
        x = np.broadcast_to(x, (b, n_v, 3))
    if x.shape != (b, n_v, 3) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial vertices must be finite with shape ({n_v}, 3) or ({b}, {n_v}, 3)")
    v = np.zeros_like(x) if velocities is None else np.broadcast_to(np.asarray(velocities, dtype=np.float64), x.shape)
    f = model.faces_np
    tri = x[:, f]  # (B,T,3,3)
    nrm = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    ln = np.linalg.norm(nrm, axis=-1, keepdims=True)
    rest_tri = model.rest_vertices[:, f]
    rest_n = np.cross(rest_tri[:, :, 1] - rest_tri[:, :, 0], rest_tri[:, :, 2] - rest_tri[:, :, 0])
    rest_ln = np.linalg.norm(rest_n, axis=-1, keepdims=True)
    fallback = np.where(rest_ln > 1e-20, rest_n / np.maximum(rest_ln, 1e-30), np.array([0.0, 0.0, 1.0]))
    d3 = np.where(ln > 1e-20, nrm / np.maximum(ln, 1e-30), fallback)

    def arr(a, dtype):
        return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=dtype, device=dev)

    return State(
        x=arr(x.reshape(-1, 3), wp.vec3),
        v=arr(v.reshape(-1, 3), wp.vec3),
        affine=wp.zeros(b * n_v, dtype=wp.mat33, device=dev),
        elem_x=arr(tri.mean(axis=2).reshape(-1, 3), wp.vec3),
        elem_v=arr(v[:, f].mean(axis=2).reshape(-1, 3), wp.vec3),
        d3=arr(d3.reshape(-1, 3), wp.vec3),
    )


def clone_state(state: State) -> State:
    return State(**{f.name: wp.clone(getattr(state, f.name)) for f in dataclasses.fields(state)})


def make_control(model: Model, body_x: np.ndarray, body_v: np.ndarray | None = None) -> Control:
    dev = model.device
    bx = np.asarray(body_x, dtype=np.float32).reshape(-1, 3)
    bv = np.zeros_like(bx) if body_v is None else np.asarray(body_v, dtype=np.float32).reshape(-1, 3)
    return Control(
        body_x=wp.array(bx, dtype=wp.vec3, device=dev),
        body_v=wp.array(bv, dtype=wp.vec3, device=dev),
        sample_face=wp.zeros(0, dtype=int, device=dev),
        sample_bary=wp.zeros(0, dtype=wp.vec3, device=dev),
        n_samples=0,
    )
