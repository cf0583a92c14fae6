"""Sweeps: validated configs, grids, runners."""
