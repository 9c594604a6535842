"""A maneuver through a narrow intersection by continuation in the opening width.

The minimum-time turn (:func:`chs_ocp.ocp.problems.turn_problem`, the scenario's ``[ocp]``) is
easy in a wide layout, where the NMPC along the centreline gives a clear warm start. The
continuation solves it there, then in layouts that step towards the target (openings narrowed,
corner cuts grown, linearly), each warm-started from the previous optimum moved with the
intersection. The optimizer is free to leave the centreline: the path only gives the warm
start of the first step and the exit line. Every step's optimum is re-simulated on the nominal
model (:func:`chs_ocp.ocp.replay.replay`): it is **accepted** only when the re-simulated train
keeps every body ``accept_margin`` clear of the pillars (exact clearance) and every dolly inside
its travel, and ends within the turn's ``lateral_tol`` of where the optimum ends (the exit
line). The re-simulation is checked at its samples, every 0.05 s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from chs_ocp.mine.layout import MineLayout
from chs_ocp.ocp.problem import Guess, SolverOptions, replay, solve
from chs_ocp.runs.common import simulation_metrics
from chs_ocp.runs.ocp_problem import build_problem, ocp_spec, optimizer_model
from chs_ocp.runs.scenario import Scenario
from chs_ocp.runs.scenario_tables import CrosscutPathTable, build_path
from chs_ocp.sim.results import Result

__all__ = ["ManeuverPlan", "PlanStep", "continuation_layouts", "continuation_start",
           "in_layout", "plan_by_continuation", "plan_through"]


def continuation_start(target: MineLayout, width: float) -> MineLayout:
    """The layout a continuation to ``target`` starts in: its openings ``width`` [m] wide,
    without corner cuts."""
    return dataclasses.replace(target, entry_width=width, crosscut_width=width, corner_cuts=())


def continuation_layouts(start: MineLayout, target: MineLayout, steps: int) -> list[MineLayout]:
    """Layouts from ``start`` (excluded) to ``target`` (included): openings interpolated
    linearly, the target's corner cuts grown from nothing.

    Raises
    ------
    ValueError
        The two differ in anything but the openings and the corner cuts.
    """
    same = ("pillar_length", "pillar_width", "crosscut_angle_deg", "n_entries", "n_crosscuts")
    for key in same:
        if getattr(start, key) != getattr(target, key):
            raise ValueError(f"the continuation changes only the openings and corner cuts: "
                             f"{key} differs ({getattr(start, key)} != {getattr(target, key)})")
    layouts = []
    for k in range(1, steps + 1):
        f = k / steps
        cuts = tuple(dataclasses.replace(c, size=f * c.size) for c in target.corner_cuts)
        layouts.append(dataclasses.replace(
            target, entry_width=(1 - f) * start.entry_width + f * target.entry_width,
            crosscut_width=(1 - f) * start.crosscut_width + f * target.crosscut_width,
            corner_cuts=cuts))
    return layouts


@dataclass(frozen=True)
class PlanStep:
    """One step of the continuation.

    Attributes
    ----------
    layout : MineLayout
        The layout solved in.
    result : Result
        The OCP's optimum (``kind = "ocp"``).
    check : dict
        Its re-simulation on the nominal model (:func:`chs_ocp.ocp.replay.replay`) with
        ``min_dolly_margin_m`` (least distance of a dolly to its travel limits [m]).
    accepted : bool
        Solved, re-simulated to the end, clear by ``accept_margin``, dollies inside.
    """

    layout: MineLayout
    result: Result
    check: dict[str, Any]
    accepted: bool


@dataclass(frozen=True)
class ManeuverPlan:
    """Result of :func:`plan_by_continuation`.

    Attributes
    ----------
    steps : list of PlanStep
        In order; the continuation stops at the first step not accepted.
    accepted : bool
        The target's step was accepted: its optimum is the maneuver.
    message : str
        Why not, or the maneuver's time and clearance.
    """

    steps: list[PlanStep]
    accepted: bool
    message: str

    def summary(self) -> list[dict[str, Any]]:
        """Every step: openings and corner cuts [m], optimal time [s], re-simulated clearance
        [m] and whether it was accepted."""
        return [{"entry_width_m": s.layout.entry_width,
                 "corner_cuts_m": [c.size for c in s.layout.corner_cuts],
                 "final_time_s": s.result.metrics["final_time_s"],
                 "resimulated_clearance_m": s.check["min_clearance_m"],
                 "accepted": s.accepted} for s in self.steps]

    @property
    def maneuver(self) -> Result | None:
        """The target's re-simulation-checked optimum, if accepted."""
        return self.steps[-1].result if self.accepted else None


def in_layout(scenario: Scenario, layout: MineLayout) -> Scenario:
    """The scenario in another layout (its entry-to-crosscut path rebuilt there)."""
    table = CrosscutPathTable.model_validate(scenario.path_table)
    return dataclasses.replace(scenario, mine=layout, path=build_path(table, layout))


def _moved(result: Result, shift: np.ndarray, n_mbc: int) -> Guess:
    """The optimum as a warm start, every MBC moved by ``shift`` (2,) [m]."""
    x = np.array(result.x, dtype=float)
    for j in range(n_mbc):
        x[:, 6 * j : 6 * j + 2] += shift
    return Guess(t=np.asarray(result.t), x=x, u=np.asarray(result.u)[: len(result.t)])


def plan_by_continuation(scenario: Scenario, target: MineLayout, steps: int = 4,
                         accept_margin: float = 0.0, ocp: Mapping[str, Any] | None = None,
                         progress: Callable[[str], None] | None = None) -> ManeuverPlan:
    """Plan the scenario's turn in ``target`` by continuation from the scenario's own layout.

    Parameters
    ----------
    scenario : Scenario
        A turn OCP (``[ocp] problem = "turn"``) with a ``[mine]`` where it is easy and a path
        from an entry into a crosscut.
    target : MineLayout
        The layout to plan in (same pillars, angle and counts).
    steps : int
        Layouts after the scenario's, the last one ``target``
        (:func:`continuation_layouts`).
    accept_margin : float
        Least exact clearance of the re-simulated train [m].
    ocp : mapping, optional
        Keys of the ``[ocp]`` table changed for the plan, e.g. ``{"margin": 0.12,
        "intervals": 80}`` (the clearance margin is kept at the grid nodes only).
    progress : callable, optional
        ``progress(text)`` per stage.

    Returns
    -------
    ManeuverPlan
    """
    return plan_through(scenario, continuation_layouts(scenario.mine, target, steps),
                        accept_margin, ocp, progress)


def plan_through(scenario: Scenario, layouts: Sequence[MineLayout], accept_margin: float = 0.0,
                 ocp: Mapping[str, Any] | None = None,
                 progress: Callable[[str], None] | None = None) -> ManeuverPlan:
    """Plan the scenario's turn in its own layout, then in each of ``layouts`` in turn, each
    warm-started from the last accepted optimum moved with the intersection; stop at the first
    step not accepted (arguments as :func:`plan_by_continuation`'s).

    Returns
    -------
    ManeuverPlan
        Accepted when every step was: the last step's optimum is the maneuver.
    """
    say = progress or (lambda text: None)
    spec = ocp_spec(scenario)
    if ocp:
        spec = dataclasses.replace(spec, **ocp)
    nominal = scenario.load_model()
    model = optimizer_model(scenario, spec, nominal)
    entry, crosscut = scenario.path_table["entry"], scenario.path_table["crosscut"]
    done: list[PlanStep] = []
    warm: Guess | None = None
    previous = scenario.mine
    for layout in [scenario.mine, *layouts]:
        here = in_layout(scenario, layout)
        if done:
            shift = layout.intersection(entry, crosscut) - previous.intersection(entry, crosscut)
            warm = _moved(done[-1].result, shift, model.n_mbc)
        say(f"plan: openings {layout.entry_width:.3f} m, corner cuts "
            f"{[round(c.size, 3) for c in layout.corner_cuts]}")
        problem, guess = build_problem(here, model, spec, warm)
        result = solve(problem, spec.transcription_method(),
                       SolverOptions(solver=spec.solver, max_iter=spec.max_iter, tol=spec.tol,
                                     hessian=spec.hessian), guess)
        sim, check = replay(result, nominal, layout=layout)
        if sim.stats.get("stop_reason") == "interrupted":
            raise KeyboardInterrupt  # Ctrl-C during the re-simulation: not a failed step
        check["min_dolly_margin_m"] = simulation_metrics(sim, nominal).get("min_dolly_margin_m")
        # the re-simulated train ends where the optimum does (past the exit line, within the
        # turn's lateral tolerance), keeps the margin and every dolly inside its travel
        arrived = max(check.get("final_position_error_m", [0.0])) <= spec.lateral_tol
        accepted = bool(result.success and check["success"] and arrived
                        and check["min_clearance_m"] >= accept_margin
                        and (check["min_dolly_margin_m"] is None
                             or check["min_dolly_margin_m"] >= 0.0))
        say(f"plan: {result.message}; T = {result.metrics['final_time_s']:.2f} s, "
            f"re-simulated clearance {check['min_clearance_m']:.3f} m, "
            f"{'accepted' if accepted else 'not accepted'}")
        done.append(PlanStep(layout, result, check, accepted))
        previous = layout
        if not accepted:
            return ManeuverPlan(done, False, f"the continuation stopped at openings "
                                f"{layout.entry_width:.3f} m: {result.message}; re-simulated "
                                f"clearance {check['min_clearance_m']:.3f} m")
    last = done[-1]
    return ManeuverPlan(done, True, f"maneuver in {last.result.metrics['final_time_s']:.2f} s, "
                                    f"re-simulated clearance "
                                    f"{last.check['min_clearance_m']:.3f} m")
