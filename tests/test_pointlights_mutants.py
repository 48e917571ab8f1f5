"""Tests that kill mutants of the point-light formulas in pointlights.py (docs/mutation.md)."""
