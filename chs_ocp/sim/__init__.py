"""Simulation: CasADi integrators and result objects."""
