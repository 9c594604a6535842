"""What a fit says: standard errors, correlations and which keys the log identifies.

At the solution of :mod:`chs_ocp.estimate.problem` the Gauss-Newton KKT matrix

    K = [[J^T J, G^T], [G, 0]]

(``J`` the Jacobian of the weighted residuals, ``G`` of the continuity gaps) gives the
covariance of the variables as the upper-left block of ``K^-1``; its parameter block is the
covariance of the estimate (with the prior rows in ``J`` when the fit has a prior: the
posterior). The information the log alone carries, in units of the prior standard deviations,
is ``F = C^-1 - I`` with ``C`` the posterior covariance of the scaled parameters: an eigenvalue
of ``F`` below 4 is a direction along which the log determines the parameters to no better
than half a prior standard deviation -- a key (or a combination of keys) that the log cannot
identify.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from chs_ocp.config.params import TerrainParams
from chs_ocp.config.problems import unit_of
from chs_ocp.estimate.problem import EstimationProblem, Fit

__all__ = ["IDENTIFIED", "WEAK", "Identifiability", "covariance", "identifiability",
           "jacobians"]

IDENTIFIED = 0.1
"""A key is identified when the log alone pins it to a tenth of its prior standard deviation
(a fortieth of its usual range) or better."""

WEAK = 0.5
"""... weakly identified up to half of it; beyond, the log does not identify it."""


def jacobians(problem: EstimationProblem) -> ca.Function:
    """``(J_r, J_g) = jacobians(w, data)``: the Jacobians of the program's residuals and
    constraints (built once, for repeated :func:`covariance` calls on one program)."""
    w = ca.MX.sym("w", problem.n_variables)
    data = ca.MX.sym("data", problem.layout.size)
    r, g = problem.residuals(w, data), problem.constraints(w, data)
    return ca.Function("jacobians", [w, data], [ca.jacobian(r, w), ca.jacobian(g, w)])


def covariance(problem: EstimationProblem, fit: Fit, jacs: ca.Function | None = None,
               variables: np.ndarray | None = None) -> np.ndarray:
    """Posterior covariance (p, p) of the scaled parameters ``q = theta / sigma_prior`` at
    the fit, with the prior rows (whether or not the fit had them: it is then defined
    whatever the log says, and :func:`identifiability` reads the log's own information from
    it). NaN if the KKT matrix is singular (a state that nothing determines: not expected
    with the start rows of :mod:`chs_ocp.estimate.problem`). ``jacs``: :func:`jacobians` of
    the program, if built already. ``variables``: indices into the program's variables
    ``w`` whose joint covariance (n, n) is returned instead (the moving-horizon estimator's
    last node and keys; positive semi-definite within rounding)."""
    p = problem.n_theta
    n_w = fit.w.size
    chosen = np.arange(n_w - p, n_w) if variables is None else np.asarray(variables)
    jacs = jacobians(problem) if jacs is None else jacs
    jr, jg = (ca.sparsify(ca.DM(m)) for m in jacs(fit.w, problem.data))
    if jr.size1() == problem.n_measurements + problem.n_start + problem.n_arrival:
        rows = ca.DM(p, n_w)  # a fit without prior rows: the prior's
        for k in range(p):
            rows[k, n_w - p + k] = 1.0
        jr = ca.vertcat(jr, rows)
    n_g = jg.size1()
    kkt = ca.vertcat(ca.horzcat(ca.mtimes(jr.T, jr), jg.T),
                     ca.horzcat(jg, ca.DM(n_g, n_g)))
    rhs = ca.DM(n_w + n_g, chosen.size)
    for k, index in enumerate(chosen):
        rhs[int(index), k] = 1.0
    solution = np.asarray(ca.solve(kkt, rhs, "qr"), dtype=float)[chosen]
    cov = 0.5 * (solution + solution.T)
    if not np.all(np.isfinite(cov)):
        return np.full(cov.shape, np.nan)
    eig = np.linalg.eigvalsh(cov)
    # the keys' covariance is positive definite; a joint one with states may be singular
    # within rounding (fast states that forget their start are functions of the others)
    if np.any(eig <= 0.0) if variables is None else np.any(eig < -1e-9 * eig.max()):
        return np.full(cov.shape, np.nan)
    return cov


@dataclass(frozen=True)
class Identifiability:
    """Which keys a log identifies (:func:`identifiability`).

    Attributes
    ----------
    data_std : numpy.ndarray
        Standard error of every key from the log alone, in prior standard deviations
        (``inf``: the log says nothing about it), shape (p,).
    verdicts : tuple of str
        ``"identified"``, ``"weakly identified"`` or ``"not identifiable"`` per key.
    information : numpy.ndarray
        Eigenvalues of the log's information ``F`` (ascending), shape (p,).
    directions : numpy.ndarray
        Their eigenvectors (columns), shape (p, p).
    statements : tuple of str
        Plain sentences: every key the log does not identify and every combination of keys
        that it determines only together.
    log_information : numpy.ndarray
        ``F`` itself, shape (p, p).
    """

    data_std: np.ndarray
    verdicts: tuple[str, ...]
    information: np.ndarray
    directions: np.ndarray
    statements: tuple[str, ...] = field(default=())
    log_information: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def _verdict(std: float) -> str:
    if std <= IDENTIFIED:
        return "identified"
    if std <= WEAK:
        return "weakly identified"
    return "not identifiable"


def identifiability(keys: tuple[str, ...], cov_with_prior: np.ndarray,
                    scales: np.ndarray | None = None) -> Identifiability:
    """The log's information about ``keys`` from the posterior covariance of the scaled
    parameters with the prior rows (:func:`covariance` ``with_prior=True``).

    A key's data-only standard error is ``sqrt((F^-1)_kk)`` with ``F = C^-1 - I``; where
    ``F`` is singular along a direction the key enters, it is infinite. ``scales`` (the
    prior standard deviations, in the keys' units) put the statements in physical units.
    """
    scales = np.ones(len(keys)) if scales is None else np.asarray(scales, dtype=float)
    if not np.all(np.isfinite(cov_with_prior)):
        nan = np.full(len(keys), np.nan)
        return Identifiability(
            data_std=nan, verdicts=("undetermined",) * len(keys), information=nan,
            directions=np.full((len(keys), len(keys)), np.nan),
            statements=("the covariance is not available: the Gauss-Newton KKT matrix is "
                        "singular at the solution (a state that nothing in the log "
                        "determines)",), log_information=np.full((len(keys),) * 2, np.nan))
    info = np.linalg.inv(cov_with_prior) - np.eye(len(keys))
    info = 0.5 * (info + info.T)
    values, vectors = np.linalg.eigh(info)
    floor = 1e-10 * max(1.0, float(np.max(np.abs(values))))
    data_var = np.zeros(len(keys))
    for value, vector in zip(values, vectors.T, strict=True):
        enters = vector**2 > 1e-12
        data_var[enters] += np.inf if value <= floor else vector[enters] ** 2 / value
    data_std = np.sqrt(data_var)
    verdicts = tuple(_verdict(s) for s in data_std)
    statements = []
    for key, std, verdict in zip(keys, data_std, verdicts, strict=True):
        if verdict != "identified":
            k = keys.index(key)
            unit = unit_of(TerrainParams, key.removeprefix("terrain."))
            amount = ("says nothing about it" if not np.isfinite(std) else
                      f"alone determines it to +- {std * scales[k]:.3g}{unit} "
                      f"({std:.2g} times the prior's standard deviation)")
            statements.append(f"{key} is {verdict} from this log: the log {amount}")
    for value, vector in zip(values, vectors.T, strict=True):
        if value >= 1.0 / WEAK**2:
            continue
        involved = [(keys[k], c) for k, c in enumerate(vector) if abs(c) >= 0.3]
        if len(involved) < 2:
            continue
        combo = " ".join(f"{'+' if c >= 0 else '-'} {abs(c):.2f} {k}" for k, c in involved)
        statements.append(
            f"{' and '.join(k for k, _ in involved)} are not separated by this log: it "
            f"determines the combination {combo.lstrip('+ ')} (in prior standard "
            "deviations) " + ("not at all" if value <= floor else
                              f"to +- {1 / np.sqrt(value):.2g} only")
            + ", so a change of one can be made up by the other")
    return Identifiability(data_std=data_std, verdicts=verdicts, information=values,
                           directions=vectors, statements=tuple(statements),
                           log_information=info)
