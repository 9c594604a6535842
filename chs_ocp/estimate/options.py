"""Options of the floor estimation (``chs-ocp estimate``, :mod:`chs_ocp.estimate.fit`)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import field_validator

from chs_ocp.config.declare import choice, declared, integer, option, quantity
from chs_ocp.config.params import TerrainParams
from chs_ocp.config.problems import fields_of
from chs_ocp.physics.terrain import FLOOR_KEYS

__all__ = ["DEFAULT_KEYS", "EstimationOptions", "key_range", "parse_keys", "prior_scale"]

DEFAULT_KEYS = ("terrain.mu_y", "terrain.friction_angle_deg", "terrain.shear_modulus")
"""The floor keys that decide whether a turn can be held: lateral resistance, the friction
angle and the shear modulus of the thrust."""


def key_range(key: str) -> tuple[float, float]:
    """The plausible range (hard bounds) of the floor key ``key`` (``"terrain.mu_y"``) in
    the units of ``[terrain]``; open ends are moved inside by 1e-9 of the span."""
    info = fields_of(TerrainParams)[key.removeprefix("terrain.")]
    low, high = -math.inf, math.inf
    for item in info.metadata:
        for attr in ("ge", "gt"):
            if getattr(item, attr, None) is not None:
                low = float(getattr(item, attr))
        for attr in ("le", "lt"):
            if getattr(item, attr, None) is not None:
                high = float(getattr(item, attr))
    span = high - low
    opened = [getattr(item, "gt", None) is not None for item in info.metadata]
    if any(opened):
        low += 1e-9 * span
    if any(getattr(item, "lt", None) is not None for item in info.metadata):
        high -= 1e-9 * span
    return low, high


def prior_scale(key: str) -> float:
    """Standard deviation of the weak prior of ``key``: a quarter of its usual range (the
    declared ``usual`` of :class:`chs_ocp.config.params.TerrainParams`)."""
    extra = fields_of(TerrainParams)[key.removeprefix("terrain.")].json_schema_extra
    low, high = extra["usual"]
    return 0.25 * (high - low)


def parse_keys(keys) -> tuple[str, ...]:
    """Floor keys (a tuple, or a comma-separated string) checked: ``terrain.<key>`` of
    :data:`chs_ocp.physics.terrain.FLOOR_KEYS`, at least one, each once.

    Raises
    ------
    ValueError
        Naming the key that is not one.
    """
    if isinstance(keys, str):
        keys = tuple(k.strip() for k in keys.split(",") if k.strip())
    keys = tuple(keys)
    if not keys:
        raise ValueError("must name at least one floor key, e.g. terrain.mu_y")
    for key in keys:
        if not isinstance(key, str):
            raise ValueError(f"must be strings, got {key!r}")
        section, _, name = key.partition(".")
        if section != "terrain" or name not in FLOOR_KEYS:
            raise ValueError(f"{key!r} is not an estimable model key: the floor keys are "
                             + ", ".join(f"terrain.{k}" for k in FLOOR_KEYS))
    if len(set(keys)) != len(keys):
        raise ValueError(f"a key is given twice: {', '.join(keys)}")
    return keys


@declared
class EstimationOptions:
    """How the floor parameters are fitted to a log (:mod:`chs_ocp.estimate.problem`).

    Attributes
    ----------
    keys : tuple of str
        Floor keys of the model file to estimate (``terrain.<key>``, of
        :data:`chs_ocp.physics.terrain.FLOOR_KEYS`); the others keep their file values.
    sigma_position : float
        Standard deviation of the measured MBC positions [m].
    sigma_heading_deg : float
        Standard deviation of the measured MBC headings [deg].
    sigma_pig_angle_deg : float
        Standard deviation of the measured pig headings [deg].
    sigma_dolly : float
        Standard deviation of the measured dolly positions [m].
    pig_angles, dollies : bool
        Fit the logged pig angles / dolly positions too (if the log has them).
    stride : int
        Log samples per shooting interval (the commands may change inside one); only the
        samples at the nodes are fitted, those in between are not.
    skip_rest : bool
        Drop the samples before the train moves (:func:`chs_ocp.estimate.fit.estimate`):
        they say nothing about the floor, and a fit that starts at standstill starts on the
        kink of the smoothed Coulomb laws, where its first node's unmeasured states find
        spurious optima.
    prior : bool
        A weak Gaussian prior on every key, centred on the model file's value with a quarter
        of the key's usual range as standard deviation: keeps the problem well posed when
        the log says nothing about a key, which is then reported as such.
    integrator : {"auto", "rk4", "cvodes", "collocation"}
        How the model is carried between samples: RK4 steps or CVODES on the chain's
        explicit ``f`` (multiple shooting), or Radau collocation of its free-body DAE
        (:mod:`chs_ocp.estimate.collocation`; the collocation states are variables).
        ``"auto"`` (:meth:`method`): RK4 for one MBC; collocation for a train, whose fast
        lateral and dolly modes (about 86 1/s, 3 MBCs) ask RK4 for 34 steps per 0.1 s
        sample, each through the sparse solve of the chain's ``f`` (a 6 s log of 3 MBCs:
        over 20 minutes, against 40 s by collocation). On noisy single-MBC logs the RK4
        fit converges in fewer iterations (45 against 100-140 on the tests' turn).
    collocation_degree : int
        Radau points per log sample (``"collocation"``).
    max_iter : int
        Iteration limit of the Gauss-Newton interior-point solve.
    tol : float
        Its tolerance (IPOPT ``tol``).
    """

    keys: tuple[str, ...] = option("floor keys to estimate, e.g. terrain.mu_y",
                                   default=DEFAULT_KEYS)
    sigma_position: float = quantity("m", "noise of the measured MBC positions", default=0.02,
                                     gt=0.0, le=10.0, usual=(1e-4, 0.5))
    sigma_heading_deg: float = quantity("deg", "noise of the measured MBC headings",
                                        default=0.5, gt=0.0, le=45.0, usual=(1e-3, 5.0))
    sigma_pig_angle_deg: float = quantity("deg", "noise of the measured pig headings",
                                          default=0.5, gt=0.0, le=45.0, usual=(1e-3, 5.0))
    sigma_dolly: float = quantity("m", "noise of the measured dolly positions", default=0.02,
                                  gt=0.0, le=10.0, usual=(1e-4, 0.5))
    pig_angles: bool = option("fit the logged pig angles", default=True)
    dollies: bool = option("fit the logged dolly positions", default=True)
    stride: int = integer("log samples per shooting interval (only the samples at the "
                          "nodes are fitted)", default=1, ge=1, le=1000)
    skip_rest: bool = option("start the fit when the train moves (a standstill at the "
                             "start says nothing about the floor)", default=True)
    prior: bool = option("weak prior on every key (a quarter of its usual range)",
                         default=True)
    integrator: Literal["auto", "rk4", "cvodes", "collocation"] = choice(
        "integration of the model between samples: rk4 (fixed steps, rho h <= 1/4, "
        "symbolic derivatives), cvodes (adaptive, tolerance 1e-8: slower), collocation "
        "(Radau IIA of the chain's free-body DAE, one element per sample: L-stable) or auto "
        "(rk4 for one MBC, collocation for a train)", default="auto")
    collocation_degree: int = integer("Radau points per log sample (integrator = "
                                      "collocation; 4: below 1e-4 of the keys on a "
                                      "noise-free log)", default=4, ge=1, le=5)
    max_iter: int = integer("iteration limit of the solve", default=100, ge=1, le=10_000)
    tol: float = quantity("-", "tolerance of the solve (IPOPT tol)", default=1e-8, gt=0.0,
                          le=1.0, usual=(1e-12, 1e-3))

    @field_validator("keys", mode="before")
    @classmethod
    def _keys(cls, keys):
        return parse_keys(keys)

    def method(self, n_mbc: int) -> str:
        """The integrator used for a train of ``n_mbc`` MBCs: ``integrator``, with
        ``"auto"`` resolved (``"rk4"`` for one MBC, ``"collocation"`` for more)."""
        if self.integrator != "auto":
            return self.integrator
        return "rk4" if n_mbc == 1 else "collocation"

    @property
    def floor_keys(self) -> tuple[str, ...]:
        """The keys without ``terrain.``: the model's free floor keys, in order."""
        return tuple(k.removeprefix("terrain.") for k in self.keys)
