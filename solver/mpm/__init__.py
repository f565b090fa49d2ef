"""Warp MPM garment solver (hybrid Lagrangian/Eulerian anisotropic cloth, mesh collider)."""

from .material import GarmentMaterial, reference_stiffness_to_si, scale_rest_shape
from .model import Control, Model, State, build_model, clone_state, initial_state, make_control
from .simulate import SimResult, push_out_of_body, simulate_garment
from .solver import GridTooLarge, MPMSolver, SolverConfig

__all__ = [
    "Control",
    "GarmentMaterial",
    "GridTooLarge",
    "push_out_of_body",
    "MPMSolver",
    "Model",
    "SimResult",
    "SolverConfig",
    "State",
    "build_model",
    "clone_state",
    "initial_state",
    "make_control",
    "reference_stiffness_to_si",
    "scale_rest_shape",
    "simulate_garment",
]
