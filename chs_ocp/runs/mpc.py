"""Closed-loop NMPC from a scenario file: :func:`run_mpc` of its ``[mpc]`` table.

The ``[mpc]`` table (``t_final``, ``initial_offset``, ``initial_heading_deg``, the options of
:class:`chs_ocp.mpc.options.MPCOptions` and the sub-tables ``[mpc.weights]`` and
``[mpc.noise]``) is declared by :class:`chs_ocp.mpc.table.MpcTable` and validated when the
scenario is loaded (:attr:`chs_ocp.runs.scenario.Scenario.mpc`).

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

from chs_ocp.control.pathfollow import offset_state
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.kinematic_model import IdentificationError
from chs_ocp.mpc.options import MPCOptions
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result

__all__ = ["MpcSpec", "mpc_spec", "run_mpc"]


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
    """

    options: MPCOptions
    noise: NoiseSpec
    t_final: float
    initial_offset: float
    initial_heading_deg: float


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
    return MpcSpec(table.options(), table.noise, table.t_final, table.initial_offset,
                   table.initial_heading_deg)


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
