"""The model facade: load a model file, get its CasADi functions, names and initial states."""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from chs_ocp.config.model_file import ModelFileError, load_params
from chs_ocp.config.params import GRAVITY, ModelParams
from chs_ocp.physics import chain
from chs_ocp.physics.chain import ChainFunctions, ChainOptions, pin_loads
from chs_ocp.physics.relaxed import (
    extra_state_names,
    extra_state_scales,
    n_extra_states,
    steady_extras,
)
from chs_ocp.physics.terrain import min_end_pressure

ModelOptions = ChainOptions
"""Options of a model's equations (alias of :class:`chs_ocp.physics.chain.ChainOptions`)."""


@functools.lru_cache(maxsize=64)
def _built(params: ModelParams, options: ChainOptions) -> ChainFunctions:
    """Build the chain functions once per (parameters, options) and reuse them."""
    return chain.build_chain(params, options)


@dataclass(frozen=True)
class Model:
    """A CHS train model: parameters plus the options of its equations.

    Attributes
    ----------
    params : ModelParams
        Validated parameters (see :mod:`chs_ocp.config.params`).
    options : ModelOptions
        Exact or smoothed, traction integral, Newton steps of the dolly ``|N|`` problem.

    Notes
    -----
    The state is ``[X_i, Y_i, theta_i, vx_i, vy_i, omega_i]`` for MBC ``i = 1..N`` (6N) and the
    input ``[VtR_i, VtL_i]`` (2N), see DESIGN.md. The CasADi functions are built once per
    ``(params, options)`` and cached.
    """

    params: ModelParams
    options: ModelOptions = field(default_factory=ModelOptions)

    @property
    def n_mbc(self) -> int:
        """Number of MBCs N."""
        return self.params.n_mbc

    @property
    def relaxed(self) -> bool:
        """True for the relaxed formulation (extra states after the plant's; the exact
        oracle, :meth:`exact`, is always the seed's equations)."""
        return self.params.formulation.name == "relaxed" and not self.options.exact

    @property
    def n_plant(self) -> int:
        """Dimension of the plant state, 6N (the MBC poses and velocities)."""
        return 6 * self.n_mbc

    @property
    def nx(self) -> int:
        """State dimension: 6N, plus the extra states of the relaxed formulation
        (:mod:`chs_ocp.physics.relaxed`: ``4N + n_dollies``)."""
        return self.n_plant + (n_extra_states(self.params) if self.relaxed else 0)

    @property
    def nu(self) -> int:
        """Input dimension 2N."""
        return 2 * self.n_mbc

    @property
    def state_names(self) -> tuple[str, ...]:
        """``X_1, Y_1, theta_1, vx_1, vy_1, omega_1, X_2, ...`` (then, relaxed, ``s_R_1,
        s_L_1, ..., vyf_1, wf_1, ..., z_2, ...``)."""
        extra = extra_state_names(self.params) if self.relaxed else ()
        return (*chain.state_names(self.n_mbc), *extra)

    def state_scales(self) -> np.ndarray:
        """Typical magnitudes of the states, shape (:attr:`nx`,): 1 for the plant states (SI
        units), :func:`chs_ocp.physics.relaxed.extra_state_scales` for the extra ones."""
        extra = extra_state_scales(self.params) if self.relaxed else np.zeros(0)
        return np.concatenate([np.ones(self.n_plant), extra])

    @property
    def input_names(self) -> tuple[str, ...]:
        """``VtR_1, VtL_1, VtR_2, ...``."""
        return chain.input_names(self.n_mbc)

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of :meth:`outputs` (see :func:`chs_ocp.physics.chain.output_names`)."""
        return chain.output_names(self.n_mbc, self.params.tail)

    def functions(self) -> ChainFunctions:
        """All built functions of the model (cached)."""
        return _built(self.params, self.options)

    def dynamics(self) -> ca.Function:
        """``xdot = f(x, u)``: named inputs ``'x'`` (:attr:`nx`), ``'u'`` (2N),
        output ``'xdot'``."""
        return self.functions().dynamics

    def outputs(self) -> ca.Function:
        """``h(x, u)`` with the named scalar outputs of :attr:`output_names`."""
        return self.functions().outputs

    def exact(self) -> Model:
        """The same model with exact (non-smoothed) sign and abs everywhere."""
        return replace(self, options=replace(self.options, exact=True))

    def seed(self) -> Model:
        """The same model with the seed's contact formulation (no extra states)."""
        if self.params.formulation.name == "seed":
            return self
        seed = replace(self.params.formulation, name="seed")
        return replace(self, params=self.params.replace(formulation=seed))

    def with_terrain(self, values: Mapping[str, float]) -> Model:
        """A copy on another floor.

        Parameters
        ----------
        values : mapping
            Terrain keys (``"mu_y"`` or ``"terrain.mu_y"``) to values, validated as in a
            model file.
        """
        changes = {key.removeprefix("terrain."): float(v) for key, v in values.items()}
        params = self.params.replace(terrain=self.params.terrain.replace(**changes))
        return replace(self, params=params)

    def with_options(self, **changes) -> Model:
        """A copy with some :class:`ModelOptions` fields changed."""
        return replace(self, options=replace(self.options, **changes))

    def with_tail_rail(self, x: float, y: float, heading: float) -> Model:
        """A copy whose belt-tailpiece rail (``tail = true``) stands at this pose.

        Parameters
        ----------
        x, y : float
            Origin of the rail frame [m]; the tail dolly's ``e_D`` is measured from it.
        heading : float
            Direction of the rail, towards the train [rad].
        """
        return self.with_options(tail_rail=(float(x), float(y), float(heading)))

    def initial_state(
        self,
        x: float | None = None,
        y: float | None = None,
        theta: float | None = None,
        speed: float = 0.0,
        e_d: float | None = None,
    ) -> np.ndarray:
        """A consistent straight train: MBC 1 at ``(x, y)``, the others behind it.

        Parameters
        ----------
        x, y : float, optional
            Position of the geometric centre of MBC 1 [m] (default 0). Not allowed with a
            tail: the train is then laid out from its rail (:meth:`with_tail_rail`), the tail
            dolly at ``e_d`` on the rail and the train along the rail's heading.
        theta : float, optional
            Heading of the whole train [rad] (default 0; with a tail, the rail's).
        speed : float
            Common forward speed of every MBC [m/s] (a rigid translation: dolly rates zero;
            must be 0 with a tail, whose rail does not move).
        e_d : float, optional
            Dolly position on every MBC 2..N (and on the rail) [m]; default: middle of the
            travel range.

        Returns
        -------
        numpy.ndarray, shape (nx,)
            State vector (relaxed: the extra states at their fixed point with the tracks
            running at the ground speed, :meth:`extend`).
        """
        dolly = self.params.dolly
        if e_d is None:
            e_d = 0.5 * (dolly.travel_min + dolly.travel_max)
        if not dolly.travel_min <= e_d <= dolly.travel_max:
            raise ValueError(
                f"e_d = {e_d} m is outside the dolly travel range "
                f"[{dolly.travel_min}, {dolly.travel_max}] m"
            )
        spacings = [m.rear_pin_offset + self.params.pig.length + e_d for m in self.params.mbcs]
        if self.params.tail:
            if x is not None or y is not None or theta is not None or speed != 0.0:
                raise ValueError(
                    "a tail = true train is laid out from its rail (Model.with_tail_rail): "
                    "x, y and theta cannot be given, and speed must be 0"
                )
            rx, ry, theta = self.options.tail_rail
            offset = sum(spacings)  # rail origin -> MBC 1 along the rail heading
            x, y = rx + offset * math.cos(theta), ry + offset * math.sin(theta)
        x, y, theta = (0.0 if v is None else v for v in (x, y, theta))
        direction = np.array([math.cos(theta), math.sin(theta)])
        centre = np.array([x, y], dtype=float)
        state = []
        for j in range(self.n_mbc):
            if j > 0:
                centre = centre - spacings[j - 1] * direction
            state += [centre[0], centre[1], theta, speed, 0.0, 0.0]
        return self.extend(np.array(state), np.full(self.nu, float(speed)))

    def extend(self, x, u) -> np.ndarray:
        """The full state from a plant state: the extra states at their fixed point.

        Parameters
        ----------
        x : array_like, shape (6N,) or (nx,)
            Plant state (a full state is returned unchanged).
        u : array_like, shape (2N,)
            Track speeds the extra states are at rest for [m/s].

        Returns
        -------
        numpy.ndarray, shape (nx,)
            ``x`` followed by :func:`chs_ocp.physics.relaxed.steady_extras` (relaxed only).
        """
        x = np.asarray(x, dtype=float).ravel()
        if not self.relaxed or x.size == self.nx:
            return x
        return np.concatenate([x, steady_extras(self.params, x, u)])

    def check_state(self, x) -> str | None:
        """Report a geometrically impossible state, or ``None`` if the state is valid.

        A pin beyond the pig's reach (no loop closure) or a dolly beyond its hard travel
        limits is an event that simulations stop at; it is never integrated through.

        Parameters
        ----------
        x : array_like, shape (nx,)
            State.
        """
        if self.n_mbc == 1 and not self.params.tail:
            return None
        reach, e_d = (np.array(v).ravel() for v in self.functions().reach(x))
        dolly = self.params.dolly
        for j, (rho, e) in enumerate(zip(reach, e_d, strict=True)):
            if not rho < 1.0:
                return (
                    f"pig {j + 1}: the rear pin of MBC {j + 1} is out of the pig's reach "
                    f"(lateral offset {rho:.3f} L in the frame of dolly {j + 2})"
                )
            if not dolly.travel_min <= e <= dolly.travel_max:
                return (
                    f"dolly {j + 2}: e_D = {e:.3f} m is beyond its hard travel limits "
                    f"[{dolly.travel_min}, {dolly.travel_max}] m"
                )
        return None


def check_lift_off(params: ModelParams) -> None:
    """Reject parameters for which the linear pressure is negative at a track end.

    Every MBC is checked with its own pin loads (half a pig at the rear pin, dolly plus half a
    pig at the dolly) with the dolly at both ends of its travel (the pressure is linear in the
    dolly position, so the ends are the worst cases).

    Parameters
    ----------
    params : ModelParams
        Parameters to check.

    Raises
    ------
    ModelFileError
        Naming the file and the key responsible: the CG offset (lift-off without pin loads),
        ``pig.mass`` (with the rear pin load alone), or the dolly travel limit.
    """
    source = params.source or "<params>"
    for j, m in enumerate(params.mbcs):
        weight = m.mass * GRAVITY
        rear = pin_loads(params, j)  # without the dolly
        cases = [("mbc.cg_offset_x" if abs(m.cg_offset_x) / m.track_length
                  >= abs(m.cg_offset_y) / m.tread else "mbc.cg_offset_y", [], "the CG offset"),
                 ("pig.mass", rear, "the rear pin load")]
        if j > 0:
            cases += [(f"dolly.{limit}", pin_loads(params, j, getattr(params.dolly, limit)),
                       f"the pin loads with the dolly at its {limit}")
                      for limit in ("travel_min", "travel_max")]
        for key, loads, cause in cases:
            pmin = min_end_pressure(m, weight, loads)
            if pmin <= 0.0:
                raise ModelFileError(
                    source, key,
                    f"MBC {j + 1}: {cause} lifts a track end off the ground "
                    f"(linear pressure {pmin:.0f} Pa <= 0 at a track end)",
                )


def load_model(
    path: str | os.PathLike,
    overrides: Mapping[str, object] | None = None,
    options: ModelOptions | None = None,
) -> Model:
    """Load and validate a model file.

    Parameters
    ----------
    path : str or os.PathLike
        TOML model file (schema in DESIGN.md, see ``models/README.md``).
    overrides : mapping, optional
        Dotted keys replacing file values before validation, e.g. ``{"terrain.mu_y": 0.6}``.
    options : ModelOptions, optional
        Options of the equations (exact/smoothed, traction integral).

    Returns
    -------
    Model

    Raises
    ------
    ModelFileError
        Unknown, missing or invalid keys and physically impossible values, naming file and key.
    """
    params = load_params(path, overrides)
    check_lift_off(params)
    return Model(params=params, options=options or ModelOptions())
