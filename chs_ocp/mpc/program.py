"""The NMPC's nonlinear program: built once per controller, solved every control period.

One builder serves both structures of :mod:`chs_ocp.mpc.controller`: the decision variables are the
predicted poses and track speeds of a set of *free* MBCs (all of them for the centralized
controller, one for each agent of the decentralized one); every other MBC's poses over the
horizon are parameters (its neighbours' shared predictions). Multiple shooting over ``K``
periods ``T_s`` on a prediction of :mod:`chs_ocp.mpc.prediction` (the identified kinematics:
node states ``q`` the poses; or the model file's chain: ``q`` its whole scaled state, with
Radau collocation variables ``c`` per stage), stage-wise variables::

    stage k < K:  x_k = [q_k, v_k],  controls [u_k, c_k, σ_k (k >= 1)]
    stage K:      x_K = [q_K, v_K],  controls [σ_K]

``v_k`` is the track speed applied before node ``k`` (``v_0`` the input applied last): a
state for fatrop and the dynamic prediction, so that no row couples two stages (the layout
whose structure fatrop detects), else substituted (``v_k = u_{k-1}``: 10 % faster with IPOPT
and sqpmethod). Every stage's rows start with its gaps (``q_{k+1}``, ``v_{k+1} = u_k``).
The dynamic prediction's stage equations are one SX Function mapped over the stages (and its
constraint Jacobian the mapped stage Jacobian), so that the compiled code holds them once.

Cost (a sum over the nodes ``k = 1..K``, the last weighted ``terminal`` times more)::

    lateral e_y² + heading e_psi² + progress e_s²          per free MBC, about its reference
  + track |u_k - u_ff,k|² + rate |u_k - v_k|²                per free MBC (v_k = u_k-1)
  + dolly (e_D - e_D,ref)²                                  per dolly touching a free MBC
  + slack_linear σ + slack_quadratic σ²                     every slack

``e_s, e_y`` are the along- and cross-track components of the MBC centre's offset from its
reference point and ``e_psi`` the heading error there (the reference point, tangent,
feed-forward track speeds ``u_ff`` and dolly positions ``e_D,ref`` are parameters, laid out
by the controller's reference, :mod:`chs_ocp.mpc.reference`: the mine path with the dollies at
mid-travel, or a planned maneuver).

Constraints: the shooting gaps; the initial node state and applied input; ``|u| <= V_max``
(bounds); ``|u_k - v_k| <= a_max T_s``; the prediction's node rows (dynamic: slips within
the traction limit, pin forces within their rating, each softened by a slack); dolly
travel ``e_min + m_d - σ <= e_D <= e_max - m_d + σ``; and for
every body touching a free MBC and each of its ``M`` nearest obstacles the four corners
beyond a *separating line* ``n . c >= h + margin - σ`` (the line, a parameter, is the
separating axis of the body's predicted outline and the obstacle, recomputed every period
from the shifted previous plan: a conservative, smooth and cheap form of the clearance, since
a convex body on the far side of a line is clear of a convex obstacle on the near side).
The slacks make every step feasible; ``soft = False`` fixes them at zero.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import casadi as ca
import numpy as np

from chs_ocp.config.declare import declared, quantity
from chs_ocp.mpc.kinematic_model import geometry_function
from chs_ocp.mpc.prediction import DynamicPrediction, KinematicPrediction
from chs_ocp.physics.model import Model

__all__ = ["MPCWeights", "NlpLayout", "Packer", "Prediction", "build_nlp", "relevant_links"]

Prediction = KinematicPrediction | DynamicPrediction
"""What a program predicts with."""


_WEIGHT_MAX = 1e8
"""Largest cost weight (a weight is relative to the others: beyond this the program is badly
scaled)."""


@declared
class MPCWeights:
    """Weights of the NMPC cost (see the module docstring); ``[mpc.weights]`` of a scenario.

    Every weight is in ``[0, 1e8]`` (``terminal`` in ``[0, 1e4]``).

    Attributes
    ----------
    lateral, heading, progress : float
        Path-following errors [1/m², 1/rad², 1/m²].
    track, rate : float
        Track-speed deviation from the feed-forward and its change per period [s²/m²].
    dolly : float
        Dolly offset from its reference (mid-travel, or the plan's) [1/m²].
    terminal : float
        Factor on the path terms of the last node [-].
    slack_linear, slack_quadratic : float
        Exact-penalty weights of the slacks [1/m, 1/m²].
    """

    lateral: float = quantity("1/m^2", "weight of the lateral path error", default=20.0,
                              ge=0.0, le=_WEIGHT_MAX)
    heading: float = quantity("1/rad^2", "weight of the heading error", default=20.0,
                              ge=0.0, le=_WEIGHT_MAX)
    progress: float = quantity("1/m^2", "weight of the along-track (progress) error",
                               default=2.0, ge=0.0, le=_WEIGHT_MAX)
    track: float = quantity("s^2/m^2", "weight of the track speeds' deviation from the "
                                       "feed-forward", default=0.5, ge=0.0, le=_WEIGHT_MAX)
    rate: float = quantity("s^2/m^2", "weight of the track speeds' change per period",
                           default=20.0, ge=0.0, le=_WEIGHT_MAX)
    dolly: float = quantity("1/m^2", "weight of the dolly offset from its reference", default=1.0,
                            ge=0.0, le=_WEIGHT_MAX)
    terminal: float = quantity("-", "factor on the path terms of the last node", default=5.0,
                               ge=0.0, le=1e4, usual=(1.0, 100.0))
    slack_linear: float = quantity("1/m", "linear exact-penalty weight of the slacks",
                                   default=1.0e3, ge=0.0, le=_WEIGHT_MAX)
    slack_quadratic: float = quantity("1/m^2", "quadratic penalty weight of the slacks",
                                      default=1.0e4, ge=0.0, le=_WEIGHT_MAX)


class Packer:
    """Named blocks of a flat vector (parameters or variables), in order.

    Parameters
    ----------
    blocks : sequence of (str, tuple of int)
        Name and shape of each block; a block is stored row-major.
    """

    def __init__(self, blocks) -> None:
        self.shapes = dict(blocks)
        self.offsets: dict[str, int] = {}
        size = 0
        for name, shape in self.shapes.items():
            self.offsets[name] = size
            size += int(np.prod(shape))
        self.size = size

    def pack(self, **values) -> np.ndarray:
        """The flat vector of every block (missing blocks: zero; a block of size zero, which
        a layout leaves out, takes no value)."""
        flat = np.zeros(self.size)
        for name, value in values.items():
            view = self.view(flat, name)
            if view.size:
                view[...] = value
        return flat

    def view(self, flat: np.ndarray, name: str) -> np.ndarray:
        """A view of one block of ``flat`` in its shape."""
        start = self.offsets[name]
        shape = self.shapes[name]
        return flat[start : start + int(np.prod(shape))].reshape(shape)


def relevant_links(n_mbc: int, n_pig: int, free: tuple[int, ...]) -> tuple[int, ...]:
    """Pigs (0-based) whose pin or dolly is on a free MBC (pig j joins MBCs j and j+1)."""
    return tuple(j for j in range(n_pig) if j in free or j + 1 in free)


class NlpLayout(NamedTuple):
    """A built NMPC program and how to fill and read it.

    Attributes
    ----------
    solver : callable
        The ``nlpsol`` behind the block order (:class:`_Reordered`): ``solver(x0, p, lbx,
        ubx, lbg, ubg, lam_x0, lam_g0) -> dict`` of flat arrays, and ``stats()``.
    variables, parameters : Packer
        Blocks ``q`` (K+1, 3F), ``u`` (K, 2F), ``slack`` (K, S) (nodes 1..K) and ``poses``
        (K+1, 3N), ``u_prev`` (2F), ``ref`` (K+1, F, 3), ``u_ff`` (K, 2F), ``dolly_ref``
        (K+1, L), ``planes`` (K+1, B, M, 3).
    lbx, ubx, lbg, ubg : numpy.ndarray
        Bounds.
    free : tuple of int
        The free MBCs (0-based).
    bodies : tuple of int
        Bodies with clearance rows (indices into ``clearance_names``).
    links : tuple of int
        Pigs with dolly rows.
    g_shift : numpy.ndarray of int
        For every constraint row, the row of the same constraint one node later (itself at
        the last node): ``lam_g[g_shift]`` shifts the multipliers with the plan.
    """

    solver: _Reordered
    variables: Packer
    parameters: Packer
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    free: tuple[int, ...]
    bodies: tuple[int, ...]
    links: tuple[int, ...]
    g_shift: np.ndarray


def build_nlp(
    model: Model,
    prediction: Prediction,
    free: tuple[int, ...],
    *,
    period: float,
    horizon: int,
    n_planes: int,
    track_speed_max: float,
    track_accel_max: float,
    margin: float,
    dolly_margin: float,
    weights: MPCWeights,
    soft: bool,
    solver: str,
    solver_options: dict,
    hessian: Literal["exact", "gauss-newton"] = "exact",
    nlpsol: Callable[[str, str, dict, dict], Any] = ca.nlpsol,
) -> NlpLayout:
    """Build the program of the module docstring for the MBCs ``free``.

    Parameters
    ----------
    model : Model
        The train (geometry, dolly limits).
    prediction : KinematicPrediction or DynamicPrediction
        What the program predicts with (:mod:`chs_ocp.mpc.prediction`), for the MBCs ``free``.
    free : tuple of int
        Free MBCs (0-based, increasing).
    period : float
        Control period ``T_s`` [s].
    horizon : int
        Number of periods ``K``.
    n_planes : int
        Separating lines per body and node ``M`` (its nearest obstacles).
    track_speed_max, track_accel_max : float
        ``V_max`` [m/s] and ``a_max`` [m/s²].
    margin, dolly_margin : float
        Clearance to the obstacles [m] and distance kept from the dolly travel limits [m].
    weights : MPCWeights
        Cost weights.
    soft : bool
        Slacks on the dolly and clearance rows (else they are hard).
    solver : str
        CasADi ``nlpsol`` plugin (``"ipopt"``, ``"sqpmethod"``, ``"fatrop"``).
    solver_options : dict
        Its options.
    hessian : {"exact", "gauss-newton"}
        Hessian of the Lagrangian: CasADi's exact one, or the cost's alone (the
        Gauss-Newton matrix of the least-squares cost: no second derivatives of the
        dynamics, the standard of real-time NMPC).
    nlpsol : callable, optional
        Builds the solver, ``nlpsol(name, plugin, nlp, options)``: ``casadi.nlpsol``
        (default, CasADi's virtual machine) or e.g.
        :func:`chs_ocp.sim.codegen.compiled_nlpsol` (compiled derivative functions).

    Returns
    -------
    NlpLayout
    """
    params = model.params
    n, k_hor, nf = params.n_mbc, int(horizon), len(free)
    links = relevant_links(n, params.n_pig, free)
    bodies = tuple(free) + tuple(n + j for j in links)
    n_node = len(prediction.slack_kinds)
    n_slack = 2 * len(links) + len(bodies) + n_node
    geometry = geometry_function(model)
    dolly = params.dolly
    n_q, n_c = prediction.n_state, prediction.n_extra

    # v_k as states, so that no row couples two stages: fatrop's layout, and the dynamic
    # program's (measured with it); the kinematic program for IPOPT / sqpmethod is 10 %
    # faster with v_k = u_k-1 substituted (benchmarks/README.md)
    stagewise = solver == "fatrop" or prediction.mapped
    variables = Packer([("q", (k_hor + 1, n_q)), ("v", (k_hor + 1, 2 * nf if stagewise else 0)),
                        ("u", (k_hor, 2 * nf)), ("c", (k_hor, n_c)),
                        ("slack", (k_hor, n_slack))])  # slack row k - 1: node k
    parameters = Packer([("q0", (n_q,)), ("poses", (k_hor + 1, 3 * n)), ("u_prev", (2 * nf,)),
                         ("ref", (k_hor + 1, nf, 3)), ("u_ff", (k_hor, 2 * nf)),
                         ("dolly_ref", (k_hor + 1, len(links))),
                         ("planes", (k_hor + 1, len(bodies), n_planes, 3)),
                         ("model", (prediction.n_param,))])  # the prediction's coefficients
    q = [ca.SX.sym(f"q_{k}", n_q) for k in range(k_hor + 1)]
    u = [ca.SX.sym(f"u_{k}", 2 * nf) for k in range(k_hor)]
    c = [ca.SX.sym(f"c_{k}", n_c) for k in range(k_hor)]
    slack = [None] + [ca.SX.sym(f"slack_{k}", n_slack) for k in range(1, k_hor + 1)]
    p = ca.SX.sym("p", parameters.size)
    u_prev = p[parameters.offsets["u_prev"] : parameters.offsets["u_prev"] + 2 * nf]
    v = ([ca.SX.sym(f"v_{k}", 2 * nf) for k in range(k_hor + 1)] if stagewise
         else [u_prev, *u])  # else the previous input itself

    def block(name: str, k: int) -> ca.SX:
        shape = parameters.shapes[name]
        width = int(np.prod(shape[1:]))
        start = parameters.offsets[name] + k * width
        return p[start : start + width]

    mapped = prediction.mapped  # the dynamic stages: one mapped Function, not inlined rows
    rows = _Rows()
    cost = 0.0
    rate = track_accel_max * period
    q0 = p[parameters.offsets["q0"] : parameters.offsets["q0"] + n_q]
    model_p = p[parameters.offsets["model"] : parameters.offsets["model"] + prediction.n_param]

    def initial() -> None:
        rows.add(q[0] - q0, 0.0, 0.0, "initial", 0)
        if stagewise:
            rows.add(v[0] - u_prev, 0.0, 0.0, "initial", 0)

    if not stagewise:  # the earlier program's order (the OCP's NMPC warm start depends on it)
        initial()
    for k in range(k_hor + 1):
        if k < k_hor:  # the gaps first (what fatrop's structure detection needs)
            if mapped:
                rows.mapped("gap", k, prediction.n_gap)
            else:
                rows.add(prediction.stage(q[k], u[k], c[k], q[k + 1], model_p), 0.0, 0.0,
                         "gap", k)
            if stagewise:
                rows.add(v[k + 1] - u[k], 0.0, 0.0, "gap_v", k)
        if k == 0 and stagewise:  # after stage 0's gaps
            initial()
        if k < k_hor:
            if mapped:
                rows.mapped("collocation", k, prediction.n_path)
            rows.add(u[k] - v[k], -rate, rate, "rate", k)
            cost += weights.track * ca.sumsqr(u[k] - block("u_ff", k))
            cost += weights.rate * ca.sumsqr(u[k] - v[k])
        if k == 0:
            continue
        cost += weights.slack_linear * ca.sum1(slack[k])
        cost += weights.slack_quadratic * ca.sumsqr(slack[k])
        factor = weights.terminal if k == k_hor else 1.0
        known, pose = block("poses", k), prediction.poses(q[k])
        full = ca.vertcat(*[pose[3 * free.index(i) : 3 * free.index(i) + 3] if i in free
                            else known[3 * i : 3 * i + 3] for i in range(n)])
        ref = block("ref", k)
        for a in range(nf):
            x, y, theta = pose[3 * a], pose[3 * a + 1], pose[3 * a + 2]
            rx, ry, psi = ref[3 * a], ref[3 * a + 1], ref[3 * a + 2]
            dx, dy = x - rx, y - ry
            along = ca.cos(psi) * dx + ca.sin(psi) * dy
            across = -ca.sin(psi) * dx + ca.cos(psi) * dy
            cost += factor * (weights.lateral * across**2 + weights.heading * (theta - psi)**2
                              + weights.progress * along**2)
        e_d, corners = geometry(full)
        dolly_ref = block("dolly_ref", k)
        for r, j in enumerate(links):
            cost += weights.dolly * (e_d[j] - dolly_ref[r]) ** 2
            rows.add(e_d[j] + slack[k][2 * r], dolly.travel_min + dolly_margin, ca.inf,
                     "dolly", k)
            rows.add(e_d[j] - slack[k][2 * r + 1], -ca.inf, dolly.travel_max - dolly_margin,
                     "dolly", k)
        planes = block("planes", k)
        for r, b in enumerate(bodies):
            sigma = slack[k][2 * len(links) + r]
            for m in range(n_planes):
                nx, ny, h = (planes[3 * (r * n_planes + m) + i] for i in range(3))
                for corner in range(4):
                    rows.add(nx * corners[b, 2 * corner] + ny * corners[b, 2 * corner + 1] - h
                             + sigma, margin, ca.inf, "clearance", k)
        for r, node in enumerate(prediction.node_rows(q[k], c[k] if k < k_hor else None)):
            sigma = slack[k][n_slack - n_node + r]
            if np.isfinite(node.lower):
                rows.add(node.rows + sigma, node.lower, ca.inf, node.kind, k)
            rows.add(node.rows - sigma, -ca.inf, node.upper, node.kind, k)

    # Stage-wise order for the solver: (block, row) of every stage's pieces, in order.
    def states(k: int) -> list[tuple[str, int]]:
        return [("q", k), ("v", k)] if stagewise else [("q", k)]

    stages = [[*states(k), ("u", k)] + ([("c", k)] if n_c else [])
              + ([("slack", k - 1)] if k else []) for k in range(k_hor)]
    stages.append([*states(k_hor), ("slack", k_hor - 1)])
    symbols = {"q": q, "v": v, "u": u, "c": c, "slack": slack[1:]}
    w = ca.vertcat(*[symbols[name][row] for stage in stages for name, row in stage])
    order = np.concatenate([variables.offsets[name] + row * variables.shapes[name][1]
                            + np.arange(variables.shapes[name][1])
                            for stage in stages for name, row in stage])
    if hessian == "gauss-newton":
        solver_options = {**solver_options,
                          "hess_lag": _cost_hessian(w, p, cost, rows.size,
                                                    triangular=solver == "ipopt")}
    if solver == "fatrop":
        solver_options = {**solver_options, "equality": rows.equality()}
    nlp, jac_g = rows.nlp(w, p, cost, prediction, variables, order, k_hor,
                          jacobian=solver == "ipopt")
    if jac_g is not None:
        solver_options = {**solver_options, "jac_g": jac_g}
    nlp_solver = nlpsol(f"nmpc_{'_'.join(str(i + 1) for i in free)}", solver, nlp,
                        solver_options)
    lower = variables.pack(q=-np.inf, v=-np.inf, u=-track_speed_max, c=-np.inf, slack=0.0)
    upper = variables.pack(q=np.inf, v=np.inf, u=track_speed_max, c=np.inf,
                           slack=np.inf if soft else 0.0)
    return NlpLayout(_Reordered(nlp_solver, order), variables, parameters, lower, upper,
                     np.array(rows.lower), np.array(rows.upper), tuple(free), bodies, links,
                     rows.shift())


class _Rows:
    """The program's constraint rows in the solver's order, with their bounds and keys.

    A row is an SX expression, or a placeholder for ``count`` rows of a mapped stage Function
    (``"gap"``: the stage function's first output, ``"collocation"``: its second).
    """

    def __init__(self) -> None:
        self.pieces: list = []  # ("sx", expr) or ("map", output, stage)
        self.lower: list[float] = []
        self.upper: list[float] = []
        self.keys: list[tuple[str, int, int]] = []  # (kind, node, index within kind, node)
        self._counts: dict[tuple[str, int], int] = {}

    @property
    def size(self) -> int:
        """Number of rows."""
        return len(self.keys)

    def _keys(self, kind: str, k: int, count: int, low: float, high: float) -> None:
        start = self._counts.get((kind, k), 0)
        self._counts[(kind, k)] = start + count
        self.keys.extend((kind, k, start + j) for j in range(count))
        self.lower.extend([low] * count)
        self.upper.extend([high] * count)

    def add(self, row, low: float, high: float, kind: str, k: int) -> None:
        """Rows ``low <= row <= high`` of ``kind`` at node ``k``."""
        self.pieces.append(("sx", row))
        self._keys(kind, k, row.numel(), low, high)

    def mapped(self, output: str, k: int, count: int) -> None:
        """``count`` equality rows of the mapped stage function's ``output`` at stage ``k``."""
        self.pieces.append(("map", output, k))
        self._keys(output, k, count, 0.0, 0.0)

    def equality(self) -> list[bool]:
        """Which rows are equalities."""
        return [lo == hi for lo, hi in zip(self.lower, self.upper, strict=True)]

    def shift(self) -> np.ndarray:
        """For every row, the row of the same constraint one node later (itself at the last
        node): ``lam_g[shift]`` shifts the multipliers with the plan."""
        index = {key: r for r, key in enumerate(self.keys)}
        return np.array([index.get((kind, k + 1, j), r)
                         for r, (kind, k, j) in enumerate(self.keys)])

    def nlp(self, w: ca.SX, p: ca.SX, cost: ca.SX, prediction: Prediction,
            variables: Packer, order: np.ndarray, k_hor: int,
            jacobian: bool) -> tuple[dict, ca.Function | None]:
        """The program for ``nlpsol`` and, for MX with ``jacobian``, its ``jac_g``: SX when
        every row is SX; else MX, the SX rows as one Function and the stage equations of
        ``prediction`` mapped over the stages."""
        sx = [piece[1] for piece in self.pieces if piece[0] == "sx"]
        if len(sx) == len(self.pieces):
            return {"x": w, "p": p, "f": cost, "g": ca.vertcat(*sx)}, None
        w_mx, p_mx = ca.MX.sym("w", w.numel()), ca.MX.sym("p", p.numel())
        outputs = ca.Function("nmpc_rows", [w, p], [cost, *sx])(w_mx, p_mx)
        where = np.empty_like(order)
        where[order] = np.arange(order.size)  # flat block index -> position in w

        def positions(name: str, k: int, count: int = 1) -> np.ndarray:
            """Positions in ``w`` of rows ``k .. k + count - 1`` of block ``name``."""
            width = variables.shapes[name][1]
            return where[variables.offsets[name] + k * width + np.arange(count * width)]

        def columns(name: str, count: int) -> ca.MX:
            return ca.reshape(w_mx[positions(name, 0, count).tolist()],
                              variables.shapes[name][1], count)

        stage = prediction.stage_function()
        q = columns("q", k_hor + 1)
        inputs = (q[:, :-1], columns("u", k_hor), columns("c", k_hor), q[:, 1:])
        gap, path = stage.map(k_hor, "serial")(*inputs)
        stage_rows = {"gap": gap, "collocation": path}
        g, next_sx = [], iter(outputs[1:])
        for piece in self.pieces:
            g.append(next(next_sx) if piece[0] == "sx" else stage_rows[piece[1]][:, piece[2]])
        nlp = {"x": w_mx, "p": p_mx, "f": outputs[0], "g": ca.vertcat(*g)}
        if not jacobian:
            return nlp, None

        # jac_g from the SX rows' sparse Jacobian and the stage Jacobian mapped over the
        # stages (CasADi's own differentiates the whole MX program forward in 25 directions,
        # unrolled: tens of MB of C)
        jac_sx = ca.Function("nmpc_rows_jac", [w, p],
                             [ca.jacobian(ca.vertcat(*sx), w)])(w_mx, p_mx)
        args = [ca.SX.sym(name, stage.sparsity_in(i)) for i, name in enumerate(stage.name_in())]
        local = ca.vertcat(*args)
        jac_stage = ca.Function("dynamic_stage_jac", args,
                                [ca.jacobian(out, local) for out in stage(*args)])
        jac_mapped = jac_stage.map(k_hor, "serial")(*inputs)
        n_local = local.numel()
        blocks, start = [], 0
        for piece in self.pieces:
            if piece[0] == "sx":
                count = piece[1].numel()
                blocks.append(jac_sx[start : start + count, :])
                start += count
                continue
            k = piece[2]
            block = jac_mapped[0 if piece[1] == "gap" else 1][:, k * n_local : (k + 1) * n_local]
            cols = np.concatenate([positions("q", k), positions("u", k), positions("c", k),
                                   positions("q", k + 1)])
            select = ca.DM(ca.Sparsity.triplet(n_local, w.numel(), list(range(n_local)),
                                               cols.tolist()), 1.0)
            blocks.append(ca.mtimes(block, select))
        return nlp, ca.Function("nlp_jac_g", [w_mx, p_mx], [nlp["g"], ca.vertcat(*blocks)],
                                ["x", "p"], ["g", "jac_g_x"])


def _cost_hessian(w: ca.SX, p: ca.SX, cost: ca.SX, n_g: int, triangular: bool) -> ca.Function:
    """The Gauss-Newton Hessian of the Lagrangian, ``lam_f`` times the cost's exact Hessian
    (the cost is a sum of squares of affine functions of the poses, tracks and slacks: its
    Hessian is the Gauss-Newton matrix; the constraints' curvature is left out), in the
    signature of ``nlpsol``'s ``hess_lag`` option (IPOPT: the upper triangle)."""
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", n_g)
    hess = ca.hessian(cost, w)[0]
    if triangular:
        hess = ca.triu(hess)
    return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [lam_f * hess],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


class _Reordered:
    """An ``nlpsol`` whose variable vector is used in block order by its callers.

    The solver sees the stage-wise order (what structure-exploiting solvers such as fatrop
    need); callers pack and read variables block-wise (:class:`Packer`).
    """

    def __init__(self, solver: ca.Function, order: np.ndarray) -> None:
        self.solver = solver
        self.order = order

    def __call__(self, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None) -> dict:
        o = self.order
        args = {"x0": x0[o], "p": p, "lbx": lbx[o], "ubx": ubx[o], "lbg": lbg, "ubg": ubg}
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0[o]
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        sol = self.solver(**args)
        out = {k: np.asarray(v).ravel() for k, v in sol.items()}
        for key in ("x", "lam_x"):
            back = np.empty_like(out[key])
            back[o] = out[key]
            out[key] = back
        return out

    def stats(self) -> dict:
        """The solver's statistics of the last call."""
        return self.solver.stats()
