"""Closed-loop NMPC from a scenario file: the ``[mpc]`` table and :func:`run_mpc`.

Schema of ``[mpc]`` (SI units; every key optional except ``t_final``)::

    [mpc]                       # the defaults are shown
    t_final = 150.0             # required: duration of the run [s]
    period = 0.2                # control period [s]
    horizon = 20                # prediction horizon [periods]
    speed = 0.5                 # reference speed along the path [m/s]
    structure = "centralized"   # or "decentralized" (one agent per MBC)
    solver = "ipopt"            # or "sqp" (sqpmethod)
    qp_solver = "osqp"          # QP solver of "sqp" and of the RTI: osqp | qpoases | qrqp
    rti = false                 # real-time iteration: one SQP step per period (sqpmethod)
    max_iter = 50
    soft = true                 # slack-softened dolly and clearance constraints
    compile = "none"            # "auto": JIT with the system C compiler if there is one;
                                # "jit": require it
    track_speed_max = 1.0       # [m/s]
    track_accel_max = 0.5       # [m/s^2]
    margin = 0.1                # clearance kept from the pillars [m]
    # dolly_margin = 0.3        # distance kept from the dolly travel limits [m]
                                # (default: the model's end-zone width)
    n_planes = 2                # nearest obstacles per body with a clearance row
    obstacle_distance = 20.0    # obstacles farther from the path are ignored [m]
    design_radius = 10.0        # turn radius of the kinematics' identification [m]
    initial_offset = 0.0        # lateral offset of every MBC at the start [m], left positive
    initial_heading_deg = 0.0   # heading error of every MBC at the start [deg]

    [mpc.weights]               # chs_ocp.mpc.program.MPCWeights (every field optional)
    lateral = 20.0

    [mpc.noise]                 # measurement noise (standard deviations), seeded
    position = 0.0              # [m]
    heading_deg = 0.0           # [deg]
    velocity = 0.0              # [m/s]
    seed = 0

The run needs a ``[mine]`` and a ``[path]`` and places the train with ``[initial] s_head``.

**Plant and controller models.** The plant is the model file with ``[model_overrides]`` and
every ``--set model.*`` key; the NMPC's own model is the model file with ``[model_overrides]``
only. A ``--set model.terrain.mu_y=0.35`` therefore makes the floor differ from what the
controller believes: a terrain mismatch.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Callable
from typing import Any

from chs_ocp.control.pathfollow import offset_state
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.mpc.kinematic_model import IdentificationError
from chs_ocp.mpc.program import MPCWeights
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result

__all__ = ["MpcSpec", "mpc_spec", "run_mpc"]

_RUN_KEYS = {"t_final": None, "initial_offset": 0.0, "initial_heading_deg": 0.0}
_TABLES = {"weights": MPCWeights, "noise": NoiseSpec}


@dataclasses.dataclass(frozen=True)
class MpcSpec:
    """The validated ``[mpc]`` table.

    Attributes
    ----------
    options : MPCOptions
        The controller's options.
    noise : NoiseSpec
        Measurement noise.
    t_final : float
        Duration [s].
    initial_offset : float
        Initial lateral offset of every MBC [m].
    initial_heading_deg : float
        Initial heading error of every MBC [deg].
    """

    options: MPCOptions
    noise: NoiseSpec
    t_final: float
    initial_offset: float
    initial_heading_deg: float


def _check_type(scenario: Scenario, key: str, value: Any, default: Any) -> Any:
    """``value`` if it has the type of ``default`` (int promoted to float), else an error."""
    def fail(kind: str) -> None:
        raise scenario.error(key, f"must be {kind}, got {value!r}")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            fail("true or false")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            fail("an integer")
    elif isinstance(default, str):
        if not isinstance(value, str):
            fail("a string")
    else:  # a float, or None for an optional number
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            fail("a finite number")
        value = float(value)
    return value


def _build(scenario: Scenario, cls: type, prefix: str, table: dict[str, Any]):
    """An options dataclass from a table: unknown keys, types and values named by key."""
    if not isinstance(table, dict):
        raise scenario.error(prefix, f"must be a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in _TABLES}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise scenario.error(f"{prefix}.{unknown[0]}", f"unknown key (known: {sorted(fields)})")
    values = {}
    for name, value in table.items():
        f = fields[name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        values[name] = _check_type(scenario, f"{prefix}.{name}", value, default)
    return values


def _construct(scenario: Scenario, cls: type, prefix: str, values: dict[str, Any]):
    try:
        return cls(**values)
    except ValueError as exc:
        match = re.search(rf"{cls.__name__}\.(\w+)", str(exc))
        key = f"{prefix}.{match.group(1)}" if match else prefix
        raise scenario.error(key, str(exc)) from exc


def mpc_spec(scenario: Scenario) -> MpcSpec:
    """Validate the scenario's ``[mpc]`` table (its own keys first, then what it needs of
    the rest of the scenario).

    Raises
    ------
    ScenarioError
        Missing table or ``t_final``, unknown keys, wrong types or values (naming the key),
        no ``[mine]``, ``[path]`` or ``[initial] s_head``.
    """
    raw = scenario.mpc
    if raw is None:
        raise scenario.error("mpc", "run = 'mpc' needs an [mpc] table")
    table = dict(raw)
    subtables = {name: _construct(scenario, cls, f"mpc.{name}",
                                  _build(scenario, cls, f"mpc.{name}", table.pop(name, {})))
                 for name, cls in _TABLES.items()}
    run = {key: table.pop(key, default) for key, default in _RUN_KEYS.items()}
    if run["t_final"] is None:
        raise scenario.error("mpc.t_final", "missing (the duration of the run [s])")
    for key, value in run.items():
        run[key] = _check_type(scenario, f"mpc.{key}", value, 0.0)
    if not run["t_final"] > 0.0:
        raise scenario.error("mpc.t_final", f"must be > 0 [s], got {run['t_final']!r}")
    options = _construct(scenario, MPCOptions, "mpc",
                         {**_build(scenario, MPCOptions, "mpc", table),
                          "weights": subtables["weights"]})
    for key, why in (("mine", "a [mine] table"), ("path", "a [path] table")):
        if getattr(scenario, key) is None:
            raise scenario.error(key, f"the NMPC needs {why}")
    if scenario.initial.s_head is None:
        raise scenario.error("initial.s_head", "the NMPC needs the train laid along the path")
    return MpcSpec(options, subtables["noise"], **run)


def run_mpc(scenario: Scenario, out_dir: str | os.PathLike | None = None,
            progress: Callable[..., None] | None = None) -> Result:
    """Run the scenario's closed-loop NMPC (:func:`chs_ocp.mpc.closedloop.run_nmpc`).

    Parameters
    ----------
    scenario : Scenario
        With ``[mpc]``, ``[mine]``, ``[path]`` and ``[initial] s_head``.
    out_dir : str or os.PathLike, optional
        Accepted for the runner protocol; ``runs.run_scenario`` writes the files.
    progress : callable, optional
        ``progress(step, t, t_final, detail=...)``.

    Returns
    -------
    Result
        Kind ``"mpc"``, with ``metadata["mpc"]`` (the options as used) and
        ``metadata["model_file"]``.
    """
    del out_dir
    spec = mpc_spec(scenario)
    plant = scenario.load_model()
    nominal = scenario.load_nominal_model()
    x0 = initial_state(scenario, plant)
    x0 = offset_state(plant, scenario.path, x0, spec.initial_offset,
                      math.radians(spec.initial_heading_deg))
    try:
        controller = NMPC(nominal, scenario.path, scenario.mine, spec.options)
    except IdentificationError as exc:  # no steady turn at the design point
        raise scenario.error("mpc.design_radius", str(exc)) from exc
    except ValueError as exc:  # an option that does not fit the model or the path
        match = re.search(r"MPCOptions\.(\w+)", str(exc))
        raise scenario.error(f"mpc.{match.group(1)}" if match else "mpc", str(exc)) from exc
    except RuntimeError as exc:  # compile = "jit" without a working C compiler
        raise scenario.error("mpc.compile", str(exc).splitlines()[0]) from exc
    result = run_nmpc(plant, controller, x0, spec.t_final, scenario.mine, spec.noise,
                      progress)
    result.metadata["mpc"] = {
        **{k: v for k, v in dataclasses.asdict(spec).items() if k != "options"},
        "options": {k: (str(v) if k == "structure" else v)
                    for k, v in dataclasses.asdict(spec.options).items()},
    }
    result.metadata["model_file"] = str(scenario.model_file)
    result.metadata["controller_model_overrides"] = dict(scenario.file_model_overrides)
    return result
