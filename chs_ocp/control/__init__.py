"""Control design: steady states, trims, linearization, LQR/PID, pure pursuit, path-following
closed loops."""
