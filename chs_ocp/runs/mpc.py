"""Closed-loop NMPC from a scenario file: :func:`run_mpc` of its ``[mpc]`` table.

The ``[mpc]`` table (``t_final``, ``initial_offset``, ``initial_heading_deg``, the options of
:class:`chs_ocp.mpc.options.MPCOptions` and the sub-tables ``[mpc.weights]`` and
``[mpc.noise]``) is declared by :class:`chs_ocp.mpc.table.MpcTable` and validated when the
scenario is loaded (:attr:`chs_ocp.runs.scenario.Scenario.mpc`).

The run needs a ``[mine]`` and a ``[path]`` and places the train with ``[initial] s_head``.

**Reference.** By default every MBC follows the path. With ``[mpc] plan = DIR`` (a saved
turn OCP of the scenario's own model, e.g. the ``maneuver/`` of ``chs-ocp feasibility``) the
NMPC tracks the planned motion instead (:class:`chs_ocp.mpc.reference.PlanReference`): the
plan is re-simulated on the nominal model (:func:`chs_ocp.ocp.replay.replay`: the motion that
was accepted), checked clear of the scenario's pillars, and extended backwards by a straight
lead-in from where ``[initial]`` places the train to where the plan starts.

**Plant and controller models.** The plant is the model file with ``[model_overrides]`` and
every ``--set model.*`` key; the NMPC's own model is the model file with ``[model_overrides]``
only. A ``--set model.terrain.mu_y=0.35`` therefore makes the floor differ from what the
controller believes: a terrain mismatch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from chs_ocp.config.declare import ParameterError
from chs_ocp.control.pathfollow import PathTracker, offset_state
from chs_ocp.estimate.horizon import HorizonOptions, MovingHorizonEstimator
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.kinematic_model import IdentificationError
from chs_ocp.mpc.options import MPCOptions
from chs_ocp.mpc.reference import PlanReference, planned_motion
from chs_ocp.ocp.replay import replay
from chs_ocp.physics.model import Model
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.interrupt import interruptible
from chs_ocp.sim.results import Result, load_result, to_jsonable

__all__ = ["PLAN_START_TOLERANCE", "MpcSpec", "mpc_spec", "plan_reference", "run_mpc"]

PLAN_START_TOLERANCE = 0.05
"""Largest distance of an MBC from its planned pose at the start of the (lead-in extended)
plan [m]: farther, ``[initial]`` does not place the train on the plan."""


@dataclasses.dataclass(frozen=True)
class MpcSpec:
    """The ``[mpc]`` table of a scenario that the NMPC can run (:func:`mpc_spec`).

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
    plan : Path or None
        The saved maneuver to track (resolved against the scenario file), or None: the path.
    plan_rate : float
        Plan time per second of the run [-].
    plan_deviation_max : float or None
        Farthest an MBC may stray from the plan before the train is stopped [m].
    estimation : HorizonOptions or None
        The moving-horizon estimator of the floor beside the NMPC (``[mpc.estimation]``), or
        None.
    """

    options: MPCOptions
    noise: NoiseSpec
    t_final: float
    initial_offset: float
    initial_heading_deg: float
    plan: Path | None = None
    plan_rate: float = 1.0
    plan_deviation_max: float | None = None
    estimation: HorizonOptions | None = None


def mpc_spec(scenario: Scenario) -> MpcSpec:
    """The scenario's ``[mpc]`` table (validated when the scenario was loaded), checked
    against what the NMPC needs of the rest of the scenario.

    Raises
    ------
    ScenarioError
        No ``[mpc]``, ``[mine]`` or ``[path]`` table, or no ``[initial] s_head``.
    """
    table = scenario.mpc
    if table is None:
        raise scenario.error("mpc", "run = 'mpc' needs an [mpc] table")
    for key, why in (("mine", "a [mine] table"), ("path", "a [path] table")):
        if getattr(scenario, key) is None:
            raise scenario.error(key, f"the NMPC needs {why}")
    if scenario.initial.s_head is None:
        raise scenario.error("initial.s_head", "the NMPC needs the train laid along the path")
    plan = (None if table.plan is None
            else Path(os.path.normpath(Path(scenario.source).parent / table.plan)))
    return MpcSpec(table.options(), table.noise, table.t_final, table.initial_offset,
                   table.initial_heading_deg, plan, table.plan_rate,
                   table.plan_deviation_max, table.estimation)


def _first_difference(stored: dict, actual: dict, prefix: str = "") -> str:
    """The first key (dotted) whose value differs between two nested dicts."""
    for key in sorted(set(stored) | set(actual)):
        a, b = stored.get(key), actual.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found = _first_difference(a, b, f"{prefix}{key}.")
            if found:
                return found
        elif a != b:
            return f"{prefix}{key} (plan {a!r}, model file {b!r})"
    return ""


def plan_reference(scenario: Scenario, spec: MpcSpec, nominal: Model,
                   x0: np.ndarray) -> PlanReference:
    """The planned maneuver ``spec.plan`` as the NMPC's reference, checked against the
    scenario (module docstring).

    Parameters
    ----------
    scenario : Scenario
        With ``[mine]`` and ``[path]``.
    spec : MpcSpec
        With ``plan``.
    nominal : Model
        The controller's model (the plan must have been made on it).
    x0 : numpy.ndarray
        The train's initial state before the initial offset (where ``[initial]`` places it).

    Raises
    ------
    ScenarioError
        ``mpc.plan``: not a saved OCP result, planned for another train, or its
        re-simulation not clear of the scenario's pillars; ``initial.s_head``: the train
        placed ahead of the plan's start or off it.
    """
    where = spec.plan
    try:
        saved = load_result(where)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:  # absent or corrupt
        raise scenario.error("mpc.plan", f"{where}: cannot be read: {exc}") from exc
    if saved.kind != "ocp":
        raise scenario.error("mpc.plan", f"{where}: a {saved.kind!r} result, not a planned "
                             f"maneuver (a saved OCP)")
    if not saved.success:
        raise scenario.error("mpc.plan", f"{where}: the optimization did not succeed "
                             f"({saved.message}): not a plan")
    actual = json.loads(json.dumps(to_jsonable(nominal.params.to_dict())))
    differs = _first_difference(saved.metadata.get("model") or {}, actual)
    if differs:
        raise scenario.error("mpc.plan", f"{where}: planned for another train than the "
                             f"scenario's model file: {differs}; plan again (chs-ocp "
                             f"feasibility)")
    simulation, check = replay(saved, nominal, layout=scenario.mine)
    if not check["success"]:
        raise scenario.error("mpc.plan", f"{where}: its re-simulation on the scenario's model "
                             f"fails: {check['message']}")
    if check["min_clearance_m"] < 0.0:
        raise scenario.error("mpc.plan", f"{where}: its re-simulation on the scenario's model "
                             f"enters the pillars of [mine] (clearance "
                             f"{check['min_clearance_m']:.3f} m): planned for another mine?")
    motion = planned_motion(simulation, nominal)
    n = nominal.n_mbc
    starts = [np.column_stack([pose, np.zeros((n, 3))]).ravel()
              for pose in (motion.poses[0], x0[: 6 * n].reshape(n, 6)[:, :3])]
    progress = [PathTracker(nominal, scenario.path).errors(x).s[0] for x in starts]
    lead = progress[0] - progress[1]
    if abs(lead) < PLAN_START_TOLERANCE:  # the train placed at the plan's start
        lead = 0.0
    try:
        motion = motion.with_lead_in(lead)
    except ValueError as exc:
        raise scenario.error("initial.s_head", f"{where}: {exc}") from exc
    off = np.hypot(*(motion.poses[0, :, :2] - x0[: 6 * n].reshape(n, 6)[:, :2]).T)
    if off.max() > PLAN_START_TOLERANCE:
        raise scenario.error("initial.s_head", f"the train does not start on the plan {where}: "
                             f"MBC {int(np.argmax(off)) + 1} is {off.max():.3f} m from its "
                             f"planned pose")
    opts = spec.options
    return PlanReference(nominal, motion, scenario.path, opts.period, opts.horizon,
                         opts.track_speed_max, rate=spec.plan_rate,
                         deviation_max=spec.plan_deviation_max)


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
    reference = (None if spec.plan is None
                 else plan_reference(scenario, spec, nominal, initial_state(scenario, nominal)))
    try:
        with interruptible():  # (an interrupt is not a compile = "jit" failure)
            controller = NMPC(nominal, scenario.path, scenario.mine, spec.options,
                              reference=reference,
                              adaptive=(spec.estimation is not None and spec.estimation.adapt
                                        and spec.options.prediction == "kinematic"))
    except IdentificationError as exc:  # no steady turn at the design point
        raise scenario.error("mpc.design_radius", str(exc)) from exc
    except ValueError as exc:  # an option that does not fit the model or the path
        match = re.search(r"MPCOptions\.(\w+)", str(exc))
        raise scenario.error(f"mpc.{match.group(1)}" if match else "mpc", str(exc)) from exc
    except RuntimeError as exc:  # compile = "jit" without a working C compiler
        raise scenario.error("mpc.compile", str(exc).splitlines()[0]) from exc
    try:
        estimator = (None if spec.estimation is None
                     else MovingHorizonEstimator(nominal, spec.estimation, spec.options.period))
    except ParameterError as exc:  # a window the control period does not fit
        raise scenario.error(f"mpc.estimation.{exc.fields[0]}", exc.detail) from exc
    result = run_nmpc(plant, controller, x0, spec.t_final, scenario.mine, spec.noise,
                      progress, estimator=estimator)
    result.metadata["mpc"] = {
        **{k: v for k, v in dataclasses.asdict(spec).items()
           if k not in ("options", "plan", "estimation")},
        "estimation": (None if spec.estimation is None
                       else to_jsonable(dataclasses.asdict(spec.estimation))),
        "plan": None if spec.plan is None else str(spec.plan),
        "options": {k: (str(v) if k == "structure" else v)
                    for k, v in dataclasses.asdict(spec.options).items()},
    }
    result.metadata["model_file"] = str(scenario.model_file)
    result.metadata["controller_model_overrides"] = dict(scenario.file_model_overrides)
    return result
