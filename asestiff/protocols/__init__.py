"""Protocols: quasistatic compression (ε_c, ε_j), shear modulus, rheology G(ε), sweeps,
and the task spec of each (model, protocol) (:mod:`asestiff.protocols.tasks`)."""

from .quasistatic import QuasistaticPath, has_rigid_bodies
from .tasks import TaskSpec
from .compression import ROPE_COMPRESSION, UniaxialCompression, rope_tensions, run_sample
from .shear import ShearModulus, shear_stress
from .sweep import PhaseDiagram, ProductSweep
from .rheology import FIBER_RHEOLOGY, Rheology, RheologySweep, nonaffinity, run_rheology

__all__ = ["Rheology", "RheologySweep", "nonaffinity", "run_rheology", "ShearModulus", "shear_stress", "QuasistaticPath", "has_rigid_bodies", "UniaxialCompression", "PhaseDiagram", "run_sample", "rope_tensions",
           "ProductSweep", "TaskSpec", "ROPE_COMPRESSION", "FIBER_RHEOLOGY"]
