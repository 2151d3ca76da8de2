"""Numba kernels: pure functions over contiguous arrays; they never import ASE."""
