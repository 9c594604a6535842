"""Runs of scenario files: one module per run kind, shared outputs and metrics."""
