"""chs-ocp: dynamics, simulation and optimal control of continuous haulage systems.

The public API (DESIGN.md)::

    import chs_ocp as chs
    model = chs.load_model("models/chs_3mbc.toml", overrides={"terrain.mu_y": 0.6})
    f = model.dynamics()            # xdot = f(x, u)
    h = model.outputs()             # named outputs = h(x, u)
    x0 = model.initial_state(speed=0.5)
    res = chs.simulate(model, x0, controls, t_final=60.0)
    res.save("results/run1"); chs.load_result("results/run1")
    x, u = chs.trim(model, 0.5)                  # steady straight running
    sys = chs.linearize(model, x, u)             # control.StateSpace with labels
    ctl = chs.NMPC(model, path, layout, chs.MPCOptions(period=0.2, horizon=20))
    res = chs.run_nmpc(plant, ctl, x0, t_final=150.0, layout=layout)   # closed loop
    ref = chs.PlanReference(model, chs.planned_motion(sim, model), path, 0.2, 20, 1.0)
    ctl = chs.NMPC(model, path, layout, options, reference=ref)        # track a planned motion
"""

from importlib.metadata import PackageNotFoundError, version

from chs_ocp.config.errors import InputFileError
from chs_ocp.config.model_file import ModelFileError, load_params, params_from_dict
from chs_ocp.config.params import GRAVITY, ModelParams
from chs_ocp.control.linearize import linearize, path_error_model
from chs_ocp.control.steady import steady_state
from chs_ocp.control.trim import Trim, TrimError, trim
from chs_ocp.mine.clearance import clearance_function, exact_clearances
from chs_ocp.mine.layout import MineError, MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import Path, place_train
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.kinematic_model import KinematicParams, identify_kinematics
from chs_ocp.mpc.options import MPCOptions
from chs_ocp.mpc.program import MPCWeights
from chs_ocp.mpc.reference import PathReference, PlannedMotion, PlanReference, planned_motion
from chs_ocp.ocp.problem import OCP, Constraint, Guess, Objective, SolverOptions, TrackLimits
from chs_ocp.ocp.problem import solve as solve_ocp
from chs_ocp.physics.model import Model, ModelOptions, load_model
from chs_ocp.runs.scenario import Scenario, ScenarioError, load_scenario
from chs_ocp.runs.simulate import run_simulation
from chs_ocp.sim.results import Result, load_result, software_versions
from chs_ocp.sim.simulate import DEFAULT_DT, Method, SimOptions, simulate, time_grid
from chs_ocp.viz.plots import plot_result
from chs_ocp.viz.topview import animate_result, draw_train

try:
    __version__ = version("chs-ocp")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"

__all__ = [
    "DEFAULT_DT",
    "GRAVITY",
    "NMPC",
    "OCP",
    "Constraint",
    "Guess",
    "InputFileError",
    "KinematicParams",
    "MPCOptions",
    "MPCWeights",
    "Method",
    "MineError",
    "MineLayout",
    "Model",
    "ModelFileError",
    "ModelOptions",
    "ModelParams",
    "NoiseSpec",
    "Objective",
    "Path",
    "PathReference",
    "PlanReference",
    "PlannedMotion",
    "Result",
    "Scenario",
    "ScenarioError",
    "SimOptions",
    "SolverOptions",
    "TrackLimits",
    "Trim",
    "TrimError",
    "__version__",
    "animate_result",
    "clearance_function",
    "draw_train",
    "exact_clearances",
    "identify_kinematics",
    "linearize",
    "load_model",
    "load_params",
    "load_result",
    "load_scenario",
    "params_from_dict",
    "path_entry_to_crosscut",
    "path_error_model",
    "place_train",
    "planned_motion",
    "plot_result",
    "run_nmpc",
    "run_simulation",
    "simulate",
    "software_versions",
    "solve_ocp",
    "steady_state",
    "time_grid",
    "trim",
]
