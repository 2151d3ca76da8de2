"""Protocols: quasistatic compression (ε_c, ε_j) and parameter sweeps."""

from .quasistatic import QuasistaticPath, has_rigid_bodies
from .compression import UniaxialCompression, rope_tensions, run_sample
from .shear import ShearModulus, shear_stress
from .sweep import PhaseDiagram

__all__ = ["ShearModulus", "shear_stress", "QuasistaticPath", "has_rigid_bodies", "UniaxialCompression", "PhaseDiagram", "run_sample", "rope_tensions"]
