"""Protocols: quasistatic compression (ε_c, ε_j) and parameter sweeps."""

from .compression import UniaxialCompression, rope_tensions, run_sample
from .sweep import PhaseDiagram

__all__ = ["UniaxialCompression", "PhaseDiagram", "run_sample", "rope_tensions"]
