"""Several garments of one avatar (a top and a skirt) in one model on one grid, coupled.

The garments are concatenated into one mesh whose triangles know their garment (part); the
model holds per-triangle materials and per-vertex masses (model.PartMaterials), so every garment
keeps its own GarmentMaterial. All particles splat into the same grid, so where two garments come
within a stencil of each other their momenta meet on shared nodes: that is the coupling (MPM's
implicit contact; the compression-only normal stiffness of the layers keeps them apart), instead
of separate runs merged afterwards, which pass through each other.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .material import GarmentMaterial, PartMaterials
from .simulate import SimResult, simulate_garment


@dataclasses.dataclass
class Garment:
    """One garment of a coupled run. attachment: (vertex_ids, body_tri_ids, barycentrics[,
    offsets]) in this garment's vertex numbering, or None; initial_vertices default: rest."""

    rest_vertices: np.ndarray
    faces: np.ndarray
    material: GarmentMaterial = dataclasses.field(default_factory=GarmentMaterial)
    attachment: tuple | None = None
    initial_vertices: np.ndarray | None = None
    initial_velocities: np.ndarray | None = None
    name: str = ""


@dataclasses.dataclass
class MultiSimResult:
    """The coupled run's SimResult (one instance, all garments' vertices concatenated) and where
    each garment lies in it."""

    result: SimResult
    names: list
    vertex_ranges: list  # [(start, stop)] per garment into the combined vertex axis
    tri_ranges: list  # [(start, stop)] per garment into the combined triangle axis

    def positions(self, g: int) -> np.ndarray:
        """(N, V_g, 3) positions of garment g."""
        a, b = self.vertex_ranges[g]
        return self.result.positions[0, :, a:b]

    def velocities(self, g: int) -> np.ndarray:
        a, b = self.vertex_ranges[g]
        return self.result.velocities[0, :, a:b]

    @property
    def success(self) -> bool:
        return bool(self.result.success[0])


def combine_garments(garments):
    """(rest, faces, attachment, initial, initial_v, PartMaterials, vertex_ranges, tri_ranges)."""
    if not garments:
        raise ValueError("simulate_garments needs at least one garment")
    rest, faces, init, initv, tri_part = [], [], [], [], []
    att_v, att_t, att_b, att_o = [], [], [], []
    vr, tr = [], []
    v0 = t0 = 0
    any_vel = any(g.initial_velocities is not None for g in garments)
    for i, g in enumerate(garments):
        if not isinstance(g.material, GarmentMaterial):
            raise TypeError(f"garment {i} ({g.name or 'unnamed'}): material must be a GarmentMaterial")
        r = np.asarray(g.rest_vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(g.faces, dtype=np.int64).reshape(-1, 3)
        if f.size and (f.min() < 0 or f.max() >= r.shape[0]):
            raise ValueError(f"garment {i} ({g.name or 'unnamed'}): faces index outside its {r.shape[0]} vertices")
        x = r if g.initial_vertices is None else np.asarray(g.initial_vertices, dtype=np.float64).reshape(-1, 3)
        if x.shape != r.shape:
            raise ValueError(f"garment {i} ({g.name or 'unnamed'}): initial_vertices {x.shape} != rest {r.shape}")
        rest.append(r)
        faces.append(f + v0)
        init.append(x)
        if any_vel:
            initv.append(np.zeros_like(r) if g.initial_velocities is None
                         else np.broadcast_to(np.asarray(g.initial_velocities, dtype=np.float64), r.shape))
        tri_part.append(np.full(f.shape[0], i, np.int64))
        if g.attachment is not None:
            a = g.attachment
            ids = np.asarray(a[0], dtype=np.int64).reshape(-1)
            att_v.append(ids + v0)
            att_t.append(np.asarray(a[1], dtype=np.int64).reshape(-1))
            att_b.append(np.asarray(a[2], dtype=np.float64).reshape(-1, 3))
            att_o.append(np.asarray(a[3], dtype=np.float64).reshape(-1) if len(a) > 3 else np.zeros(ids.size))
        vr.append((v0, v0 + r.shape[0]))
        tr.append((t0, t0 + f.shape[0]))
        v0 += r.shape[0]
        t0 += f.shape[0]
    attachment = None
    if att_v:
        attachment = (np.concatenate(att_v), np.concatenate(att_t), np.concatenate(att_b), np.concatenate(att_o))
    mats = PartMaterials(tuple(g.material for g in garments), np.concatenate(tri_part))
    return (np.concatenate(rest), np.concatenate(faces).astype(np.int32), attachment, np.concatenate(init),
            np.concatenate(initv) if any_vel else None, mats, vr, tr)


def simulate_garments(
    garments,
    body_faces,
    body_frames,
    fps: float,
    dx: float,
    substeps: int = 400,
    device: str = "cpu",
    progress=None,
    config=None,
    check_depth: bool = True,
    resolve_initial_penetration: bool = False,
    closed_body_faces: int | None = None,
) -> MultiSimResult:
    """Simulate several garments (a list of Garment) in one model on one grid, coupled.

    Same body/scene arguments as simulate_garment (body_faces, body_frames, closed_body_faces).
    The success checks (finite, depth, stretch) are those of the combined mesh.
    """
    garments = list(garments)
    rest, faces, att, init, initv, mats, vr, tr = combine_garments(garments)
    res = simulate_garment(rest, faces, att, body_faces, body_frames, fps, [mats], dx, substeps=substeps, device=device,
                           initial_vertices=init, initial_velocities=initv, progress=progress, config=config,
                           check_depth=check_depth, resolve_initial_penetration=resolve_initial_penetration,
                           closed_body_faces=closed_body_faces)
    return MultiSimResult(res, [g.name for g in garments], vr, tr)
