"""chs-ocp: dynamics, simulation and optimal control of continuous haulage systems."""
