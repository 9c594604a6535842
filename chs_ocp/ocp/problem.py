"""Trajectory optimization of the train: the problem, stated apart from its transcription.

This module is the front of the trajectory optimizer; its pieces are

- :mod:`chs_ocp.ocp.statement`: the problem in continuous time (:class:`OCP`, with its
  :class:`TrackLimits`, :class:`Objective` and named :class:`Constraint` s);
- :mod:`chs_ocp.ocp.solver`: :func:`solve` transcribes it with a strategy of
  :mod:`chs_ocp.ocp.transcription` and solves it with IPOPT (default) or fatrop through
  ``casadi.Opti`` (:class:`SolverOptions`, warm start :class:`Guess`);
- :mod:`chs_ocp.ocp.report`: the result is a :class:`chs_ocp.sim.results.Result` of kind
  ``"ocp"`` with the solution on the grid, solver statistics and, when it fails, a report of
  the violated constraints by name;
- :mod:`chs_ocp.ocp.replay`: :func:`replay` re-simulates a solution's track speeds and measures
  how well the simulator reproduces it.
"""

from chs_ocp.ocp.replay import replay
from chs_ocp.ocp.solver import Guess, SolverOptions, solve
from chs_ocp.ocp.statement import MAX_REACH, OCP, Constraint, Objective, TrackLimits

__all__ = [
    "MAX_REACH",
    "OCP",
    "Constraint",
    "Guess",
    "Objective",
    "SolverOptions",
    "TrackLimits",
    "replay",
    "solve",
]
