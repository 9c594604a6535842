"""Physics: smoothing, track-terrain forces, one MBC, link kinematics, the chain, the Model facade
(eqs. 4.1-4.51)."""
