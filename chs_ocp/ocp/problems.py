"""Builders of the standard trajectory-optimization problems (stated with
:mod:`chs_ocp.ocp.problem`).

- :func:`straight_run_problem`: rest to rest over a distance, minimum time (known answer:
  bang-coast-bang of the track speeds, ``T = v/a + D / (v (1 - i))`` with the steady slip
  ``i``);
- :func:`turn_problem`: minimum-time turn of the train from an entry into a crosscut along a
  mine path, clear of the pillars by a margin, ending aligned with the exit straight;
- :func:`tracking_problem`: fixed time, every MBC follows the path at a prescribed speed,
  minimizing its lateral (and along-track) offsets from a reference point moving along the
  path.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from chs_ocp.mine.clearance import clearance_function, obstacles_near
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mine.path import Path
from chs_ocp.ocp.problem import OCP, Constraint, Objective, TrackLimits
from chs_ocp.physics.model import Model

#: Obstacles within this distance of the path enter the clearance constraints [m].
NEAR_PATH = 15.0


def _symbols(model: Model) -> tuple[ca.SX, ca.SX]:
    return ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)


def straight_run_problem(model: Model, distance: float, limits: TrackLimits) -> OCP:
    """Minimum time from rest to rest over ``distance`` along the heading of the train.

    Parameters
    ----------
    model : Model
        The train (straight, at the origin, heading +x).
    distance : float
        Distance of MBC 1's centre [m].
    limits : TrackLimits
        Track speed and acceleration limits.

    Returns
    -------
    OCP
        Free final time; terminal: MBC 1 at ``distance`` on the line of travel, heading
        unchanged, track speeds 0. (Pinning the lateral position and heading matters: left
        free, the optimizer wanders into the stiff, smoothed-Coulomb lateral dynamics near
        zero yaw rate and converges poorly; so does a terminal ``v_y = omega = 0``.) The
        forward speeds are not constrained to zero: with the tracks stopped the smoothed
        resistance brings an MBC to rest only asymptotically, so ``v_x = 0`` exactly would
        cost the optimum its last interval (22.56 s instead of 22.04 s for the shipped
        scenario); the stopped tracks leave a creep below 1e-4 m/s.
    """
    x, u = _symbols(model)
    x0 = model.initial_state()
    pose = [x[0] - x0[0] - distance, x[1] - x0[1], x[2] - x0[2]]
    g = ca.Function("arrive_at_rest", [x, u], [ca.vertcat(*pose, u)])
    return OCP(model=model, x0=x0, u0=np.zeros(model.nu), limits=limits,
               terminal=(Constraint("arrive at rest", g, 0.0, 0.0),),
               time_bounds=(distance / limits.speed, 4.0 * distance / limits.speed))


def exit_line(path: Path, s_exit: float) -> tuple[np.ndarray, float]:
    """Point and heading of the path at ``s_exit`` (start of the exit straight)."""
    px, py, heading, _ = path.point(s_exit)
    return np.array([float(px), float(py)]), float(heading)


def turn_problem(
    model: Model,
    layout: MineLayout,
    path: Path,
    x0: np.ndarray,
    u0: np.ndarray,
    limits: TrackLimits,
    s_exit: float,
    margin: float = 0.1,
    lateral_tol: float = 0.5,
    heading_tol_deg: float = 5.0,
    clearance_smoothing: float = 0.05,
    dolly_margin: float = 0.0,
) -> OCP:
    """Minimum-time turn into the crosscut, clear of the pillars.

    Parameters
    ----------
    model : Model
        The train.
    layout : MineLayout
        The mine (pillars and barriers near the path are constrained).
    path : Path
        Entry-to-crosscut path; the train ends on its exit straight.
    x0, u0 : numpy.ndarray
        Initial state (e.g. ``place_train``) and track speeds.
    limits : TrackLimits
        Track speed and acceleration limits.
    s_exit : float
        Arc length where the exit straight starts [m]: at the end every MBC centre is past
        it, within ``lateral_tol`` of the straight and heading along it.
    margin : float
        Clearance every MBC and pig keeps from the pillar ribs [m].
    lateral_tol : float
        Final lateral offset tolerance of every MBC centre [m].
    heading_tol_deg : float
        Final heading tolerance of every MBC [deg].
    clearance_smoothing : float
        Scale of the smooth clearance [m] (see :func:`chs_ocp.mine.clearance.clearance_function`).
    dolly_margin : float
        Distance of every dolly from its travel limits [m]
        (:attr:`chs_ocp.ocp.problem.OCP.dolly_margin`).

    Returns
    -------
    OCP
        Free final time, clearance path constraints, terminal alignment constraints.
    """
    x, u = _symbols(model)
    point, heading = exit_line(path, s_exit)
    tangent = np.array([math.cos(heading), math.sin(heading)])
    normal = np.array([-math.sin(heading), math.cos(heading)])
    rows, lower, upper = [], [], []
    tol = math.sin(math.radians(heading_tol_deg))
    for j in range(model.n_mbc):
        rel = x[6 * j : 6 * j + 2] - point
        rows += [ca.dot(rel, tangent), ca.dot(rel, normal), ca.sin(x[6 * j + 2] - heading),
                 ca.cos(x[6 * j + 2] - heading)]
        lower += [0.0, -lateral_tol, -tol, 0.0]
        upper += [math.inf, lateral_tol, tol, math.inf]
    terminal = Constraint("aligned on the exit straight",
                          ca.Function("exit", [x, u], [ca.vertcat(*rows)]), lower, upper)
    clear = clearance_function(model, layout, obstacles_near(layout, path, NEAR_PATH),
                               clearance_smoothing)
    clearance = Constraint("clearance to the pillars",
                           ca.Function("clear", [x, u], [clear(x)]), margin, math.inf)
    return OCP(model=model, x0=x0, u0=u0, limits=limits, terminal=(terminal,),
               path_constraints=(clearance,), time_bounds=(1.0, 600.0),
               objective=Objective(time=1.0, acceleration=1e-3), dolly_margin=dolly_margin)


def tracking_problem(
    model: Model,
    path: Path,
    x0: np.ndarray,
    u0: np.ndarray,
    limits: TrackLimits,
    speed: float,
    duration: float,
    intervals: int,
    along_weight: float = 0.1,
    dolly_margin: float = 0.0,
    acceleration_weight: float = 1.0,
) -> OCP:
    """Follow the path at a prescribed speed, minimizing the offsets of every MBC.

    The reference of MBC ``i`` is the path point at ``s_i(0) + speed t`` (``s_i(0)`` the
    projection of its initial centre); the integrand is ``sum_i e_lat,i^2 + w e_along,i^2``.

    Parameters
    ----------
    model : Model
        The train.
    path : Path
        The path.
    x0, u0 : numpy.ndarray
        Initial state and track speeds.
    limits : TrackLimits
        Track limits.
    speed : float
        Prescribed speed along the path [m/s].
    duration : float
        Fixed final time [s].
    intervals : int
        Number of intervals of the transcription the reference is sampled on, at its nodes
        (must match).
    along_weight : float
        Weight of the along-track offset relative to the lateral one [-].
    dolly_margin : float
        Distance of every dolly from its travel limits [m]
        (:attr:`chs_ocp.ocp.problem.OCP.dolly_margin`).
    acceleration_weight : float
        Weight of the squared track accelerations
        (:attr:`chs_ocp.ocp.problem.Objective.acceleration`)
        [s^2]: about 1 for offsets of decimetres; at 1e-2 the optimum chatters (nearly
        bang-bang steering) and IPOPT does not converge.

    Returns
    -------
    OCP
        Fixed final time, tracking objective.
    """
    x, u = _symbols(model)
    ref = ca.SX.sym("ref", 4 * model.n_mbc)
    cost = 0.0
    for j in range(model.n_mbc):
        point, tangent = ref[4 * j : 4 * j + 2], ref[4 * j + 2 : 4 * j + 4]
        rel = x[6 * j : 6 * j + 2] - point
        along = ca.dot(rel, tangent)
        lateral = tangent[0] * rel[1] - tangent[1] * rel[0]
        cost = cost + lateral**2 + along_weight * along**2
    term = ca.Function("offsets", [x, u, ref], [cost])
    times = np.linspace(0.0, duration, intervals + 1)
    s0 = [float(path.project(x0[6 * j], x0[6 * j + 1]).s) for j in range(model.n_mbc)]
    data = []
    for j in range(model.n_mbc):
        px, py, heading, _ = path.point(s0[j] + speed * times)
        data += [px, py, np.cos(heading), np.sin(heading)]
    return OCP(model=model, x0=x0, u0=u0, limits=limits, final_time=duration,
               objective=Objective(time=0.0, acceleration=acceleration_weight,
                                   terms=((term, np.array(data)),)),
               dolly_margin=dolly_margin)
