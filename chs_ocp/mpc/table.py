"""The ``[mpc]`` table of a scenario file, declared: the NMPC's options and those of its run.

Schema (SI units; every key optional except ``t_final``; the defaults are shown)::

    [mpc]
    t_final = 150.0             # required: duration of the run [s]
    initial_offset = 0.0        # lateral offset of every MBC at the start [m], left positive
    initial_heading_deg = 0.0   # heading error of every MBC at the start [deg]
    plan = "plans/turn"         # track a planned maneuver (a saved OCP result, relative to
                                # the scenario file) instead of the path (default: none)
    plan_rate = 1.0             # plan time per second of the run (0, 1]
    plan_deviation_max = 0.5    # [m] farther from the plan, the plan is stopped (default: never)
    period = 0.2                # ... and every other field of chs_ocp.mpc.options.MPCOptions

    [mpc.weights]               # chs_ocp.mpc.program.MPCWeights (every field optional)
    lateral = 20.0

    [mpc.noise]                 # chs_ocp.mpc.closedloop.NoiseSpec: measurement noise
    position = 0.0              # (standard deviations) [m], heading_deg [deg],
    seed = 0                    # velocity [m/s]; seeded

    [mpc.estimation]            # chs_ocp.estimate.horizon.HorizonOptions: the floor estimated
    window = 6.0                # beside the NMPC, window after window [s]

:class:`MpcTable` is an :class:`chs_ocp.mpc.options.MPCOptions` with the run's own keys
(keyword-only), so the option keys are declared once; :meth:`MpcTable.options` returns the
controller's options alone.
"""

from __future__ import annotations

import dataclasses
from typing import Self

from pydantic import model_validator

from chs_ocp.config.declare import RuleError, declared, fields_of, option, quantity, table
from chs_ocp.estimate.horizon import HorizonOptions
from chs_ocp.mpc.closedloop import NoiseSpec
from chs_ocp.mpc.options import MPCOptions

__all__ = ["MAX_PERIODS", "MpcTable"]

MAX_PERIODS = 20_000
"""Most control periods of a closed-loop run (``t_final / period``; one NMPC solve each): a
limit on its time."""


@declared
class MpcTable(MPCOptions):
    """``[mpc]``: the options of :class:`chs_ocp.mpc.controller.NMPC` (the fields of
    :class:`MPCOptions`, flat) and those of the closed-loop run.

    Attributes
    ----------
    t_final : float
        Duration of the run [s].
    initial_offset : float
        Lateral offset of every MBC from the path at the start [m], left positive.
    initial_heading_deg : float
        Heading error of every MBC at the start [deg].
    plan : str or None
        Directory of a saved maneuver (``result.npz`` and ``summary.json`` of a turn OCP on
        the scenario's model, e.g. the ``maneuver/`` of ``chs-ocp feasibility``), relative to
        the scenario file: every MBC tracks its planned poses and dolly positions
        (:class:`chs_ocp.mpc.reference.PlanReference`); None: the path.
    plan_rate : float
        Plan time per second of the run: below 1 the plan is run slower, which leaves track
        speed for the feedback (:class:`chs_ocp.mpc.reference.PlanReference`) [-].
    plan_deviation_max : float or None
        Farthest an MBC may stray from its planned position before the NMPC stops the plan
        and holds the train where the plan stopped [m]
        (:meth:`chs_ocp.mpc.reference.PlanReference.halt`); None: never.
    noise : NoiseSpec
        Measurement noise.
    estimation : HorizonOptions or None
        The moving-horizon estimator of the floor beside the NMPC
        (:class:`chs_ocp.estimate.horizon.MovingHorizonEstimator`); None: none.
    """

    _: dataclasses.KW_ONLY
    t_final: float = quantity("s", "duration of the run", gt=0.0, le=3600.0)
    initial_offset: float = quantity("m", "lateral offset of every MBC at the start, left "
                                          "positive", default=0.0, ge=-10.0, le=10.0,
                                     usual=(-1.0, 1.0))
    initial_heading_deg: float = quantity("deg", "heading error of every MBC at the start",
                                          default=0.0, ge=-90.0, le=90.0, usual=(-20.0, 20.0))
    plan: str | None = option("saved maneuver to track, relative to the scenario file "
                              "(default: none, the path)", default=None)
    plan_rate: float = quantity("-", "plan time per second of the run (below 1: the plan "
                                     "run slower, track speed left for the feedback)",
                                default=1.0, gt=0.0, le=1.0, usual=(0.5, 1.0))
    plan_deviation_max: float | None = quantity(
        "m", "farthest an MBC may stray from its planned position before the plan is "
             "stopped (default: never)", default=None, gt=0.0, le=100.0, usual=(0.1, 2.0))
    noise: NoiseSpec = table("measurement noise (standard deviations), seeded",
                             default_factory=NoiseSpec)
    estimation: HorizonOptions | None = table("moving-horizon estimation of the floor beside "
                                              "the NMPC (default: none)", default=None)

    @model_validator(mode="after")
    def _periods(self) -> Self:
        periods = self.t_final / self.period
        if periods > MAX_PERIODS:
            raise RuleError(("t_final", "period"),
                            f"too many control periods: t_final / period = {periods:.3g} > "
                            f"{MAX_PERIODS} (raise period or shorten t_final)")
        return self

    def options(self) -> MPCOptions:
        """The controller's options (every :class:`MPCOptions` field of the table)."""
        return MPCOptions(**{name: getattr(self, name) for name in fields_of(MPCOptions)})
