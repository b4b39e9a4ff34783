"""Probabilistic volumetric mapping of explored objects: pure numpy/scipy, no I/O devices, no Rerun."""
