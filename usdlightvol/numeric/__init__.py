"""Numerics at the bottom of the house: compiled kernels (numba), sampling warps and their pdfs, Sobol sequences, grid neighbourhoods."""
