"""Protocols: quasistatic compression (ε_c, ε_j), shear modulus, rheology G(ε), sweeps."""

from .quasistatic import QuasistaticPath, has_rigid_bodies
from .compression import UniaxialCompression, rope_tensions, run_sample
from .shear import ShearModulus, shear_stress
from .sweep import PhaseDiagram
from .rheology import Rheology, RheologySweep, nonaffinity, run_rheology

__all__ = ["Rheology", "RheologySweep", "nonaffinity", "run_rheology", "ShearModulus", "shear_stress", "QuasistaticPath", "has_rigid_bodies", "UniaxialCompression", "PhaseDiagram", "run_sample", "rope_tensions"]
