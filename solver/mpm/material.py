"""Garment material parameters in SI units and their conversion to solver constants.

All quantities are SI (m, kg, s, Pa). See docs/solver.md for how the defaults were chosen and
how the reference's normalised-unit defaults (gamma = kappa = 500) map to SI.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# Length of the reference's normalisation box in metres: the reference scales the capture so the
# body fits a unit box; a standing adult plus margin spans about 2 m. Stress-like quantities at
# equal density then scale with L_box**2 (see docs/solver.md, "SI equivalents").
REFERENCE_BOX_M = 2.0
REFERENCE_SHEAR_NORMALISED = 500.0
REFERENCE_NORMAL_NORMALISED = 500.0


def reference_stiffness_to_si(value_normalised: float, box_m: float = REFERENCE_BOX_M) -> float:
    """Map a stress-like parameter from the reference's unit-box units to Pa (same density)."""
    return float(value_normalised) * box_m * box_m


@dataclasses.dataclass(frozen=True)
class GarmentMaterial:
    """Physical parameters of one garment instance (SI).

    youngs_modulus   E [Pa] of the in-plane fixed-corotated membrane.
    poissons_ratio   nu [-], in-plane.
    density          rho [kg/m^3] of the cloth layer: areal mass rho * thickness (three quarters
                     on the vertices, one quarter on the element particles; with
                     SolverConfig(element_momentum=False) only the vertices' 0.75 rho h moves).
    shear_stiffness  gamma [Pa]: resistance of the normal direction d3 to tilting (r13, r23).
    normal_stiffness kappa [Pa]: compression-only resistance along the normal (r33 < 1).
    friction_angle   [deg]: cloth-cloth/cloth-body friction cone of the return mapping,
                     c_f = tan(friction_angle).
    thickness        h [m]: element volume = area * h.
    body_friction    Coulomb coefficient of the mesh-collider projection.
    rest_shape_alpha scale of the rest shape's Y coordinates about the attachment height.
    isotropic        ablation: fixed-corotated on the full 3x3 F, no return mapping.
    """

    youngs_modulus: float = 1.0e6
    poissons_ratio: float = 0.3
    density: float = 300.0
    shear_stiffness: float = reference_stiffness_to_si(REFERENCE_SHEAR_NORMALISED)
    normal_stiffness: float = reference_stiffness_to_si(REFERENCE_NORMAL_NORMALISED)
    friction_angle: float = 40.0
    thickness: float = 1.0e-3
    body_friction: float = 0.5
    rest_shape_alpha: float = 1.0
    isotropic: bool = False

    def __post_init__(self):
        for name in ("youngs_modulus", "density", "thickness"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"GarmentMaterial.{name} must be finite and > 0, got {v!r}")
        if not (-1.0 < self.poissons_ratio < 0.5):
            raise ValueError(f"GarmentMaterial.poissons_ratio must be in (-1, 0.5), got {self.poissons_ratio!r}")
        for name in ("shear_stiffness", "normal_stiffness", "body_friction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"GarmentMaterial.{name} must be finite and >= 0, got {v!r}")
        if not (0.0 <= self.friction_angle < 90.0):
            raise ValueError(f"GarmentMaterial.friction_angle must be in [0, 90) deg, got {self.friction_angle!r}")
        if not (math.isfinite(self.rest_shape_alpha) and self.rest_shape_alpha > 0.0):
            raise ValueError(f"GarmentMaterial.rest_shape_alpha must be > 0, got {self.rest_shape_alpha!r}")

    def replace(self, **kw) -> "GarmentMaterial":
        return dataclasses.replace(self, **kw)

    @property
    def lame(self) -> tuple[float, float]:
        """(mu, lambda) [Pa] from E and nu (3D Lame constants, used on the 2x2 in-plane block)."""
        e, nu = self.youngs_modulus, self.poissons_ratio
        mu = e / (2.0 * (1.0 + nu))
        lam = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        return mu, lam

    @property
    def friction_coefficient(self) -> float:
        return math.tan(math.radians(self.friction_angle))

    def wave_speed(self) -> float:
        """Fastest elastic wave speed [m/s] the explicit step must resolve.

        The element energy uses a quarter of the triangle volume; the moving mass is all of it
        (element momentum on) or three quarters (off). Stiffness per mass is at most
        modulus / (3 rho), which is what the bound uses.
        """
        mu, lam = self.lame
        modulus = max(lam + 2.0 * mu, self.shear_stiffness, self.normal_stiffness)
        return math.sqrt(modulus / (3.0 * self.density))


    def membrane_wave_speed(self) -> float:
        """In-plane (fixed-corotated) wave speed [m/s]: sqrt((lambda + 2 mu) / (3 rho))."""
        mu, lam = self.lame
        return math.sqrt((lam + 2.0 * mu) / (3.0 * self.density))

    def normal_wave_speed(self) -> float:
        """Wave speed of the normal column (shear gamma, compression kappa) [m/s]."""
        return math.sqrt(max(self.shear_stiffness, self.normal_stiffness) / (3.0 * self.density))


@dataclasses.dataclass(frozen=True, eq=False)
class PartMaterials:
    """One instance made of several garments (parts) of one mesh, each with its own material.

    ``materials[p]`` is part p's GarmentMaterial; ``tri_part`` (T,) names the part of every
    triangle. build_model turns it into per-triangle (stiffness, friction, isotropic) and
    per-vertex (mass) parameters, and scales each part's rest shape about its own attachment
    (``rest_shape_alpha`` of that part). One body friction per instance: the collider projection
    acts on grid nodes, which the parts share, so the parts must agree on it.
    """

    materials: tuple
    tri_part: np.ndarray

    def __post_init__(self):
        mats = tuple(self.materials)
        if not mats or not all(isinstance(m, GarmentMaterial) for m in mats):
            raise TypeError("PartMaterials.materials must be a non-empty sequence of GarmentMaterial")
        part = np.asarray(self.tri_part, dtype=np.int64).reshape(-1)
        if part.size and (part.min() < 0 or part.max() >= len(mats)):
            raise ValueError(f"PartMaterials.tri_part must lie in [0, {len(mats)}), got [{part.min()}, {part.max()}]")
        frictions = {m.body_friction for m in mats}
        if len(frictions) > 1:
            raise ValueError(f"PartMaterials: the parts' body_friction differ ({sorted(frictions)}); the collider "
                             "projection acts on the shared grid nodes, so one value per instance is needed")
        object.__setattr__(self, "materials", mats)
        object.__setattr__(self, "tri_part", part)

    @property
    def body_friction(self) -> float:
        return self.materials[0].body_friction

    def wave_speed(self) -> float:
        return max(m.wave_speed() for m in self.materials)

    def membrane_wave_speed(self) -> float:
        return max(m.membrane_wave_speed() for m in self.materials)

    def normal_wave_speed(self) -> float:
        return max(m.normal_wave_speed() for m in self.materials)


def as_material_list(materials) -> list:
    """A list of instance materials: each a GarmentMaterial or a PartMaterials."""
    if isinstance(materials, (GarmentMaterial, PartMaterials)):
        return [materials]
    mats = list(materials)
    if not mats or not all(isinstance(m, (GarmentMaterial, PartMaterials)) for m in mats):
        raise TypeError("materials must be a GarmentMaterial (or PartMaterials) or a non-empty list of them")
    return mats


def scale_rest_shape(vertices: np.ndarray, attached_ids: np.ndarray, alpha: float) -> np.ndarray:
    """Rest shape for alpha: Y' = y_a + alpha * (Y - y_a), y_a = mean Y of the attached vertices.

    With no attachment, y_a is the maximum Y of the garment (its top). X and Z are unchanged.
    """
    v = np.array(vertices, dtype=np.float64, copy=True)
    if alpha == 1.0:
        return v
    ids = np.asarray(attached_ids, dtype=np.int64)
    y_a = float(v[ids, 1].mean()) if ids.size else float(v[:, 1].max())
    v[:, 1] = y_a + alpha * (v[:, 1] - y_a)
    return v
