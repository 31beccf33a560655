"""Density-based (SIMP) reference optimiser for the linear structural problems."""

from fem_jax.topopt.filters import filter_matrix
from fem_jax.topopt.simp import SimpResult, simp

__all__ = ["SimpResult", "filter_matrix", "simp"]
