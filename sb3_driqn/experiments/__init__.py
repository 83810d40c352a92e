"""Experiments: presets, sweeps, tables and figures."""
