"""NMPC: prediction model, program, options, separating lines, controller, closed loop."""
