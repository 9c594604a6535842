"""Floor parameters from a logged run, with their uncertainty (``chs-ocp estimate``).

:func:`estimate` builds and solves the program of :mod:`chs_ocp.estimate.problem` and reads
the covariance and the identifiability from its Gauss-Newton matrix
(:mod:`chs_ocp.estimate.report`). The result, :class:`Estimate`, holds everything the command
writes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chs_ocp.estimate.log import RunLog
from chs_ocp.estimate.options import EstimationOptions
from chs_ocp.estimate.problem import (
    EstimationProblem,
    Fit,
    build_problem,
    dynamics_at,
    rk4_substeps,
    solve,
)
from chs_ocp.estimate.report import Identifiability, covariance, identifiability
from chs_ocp.physics.model import Model

__all__ = ["REST_DISTANCE", "Z95", "Estimate", "channel_residuals", "estimate"]

REST_DISTANCE = 0.02
"""With ``skip_rest``, the fit starts once an MBC has moved this far [m] (plus three times the
position noise) from where the log starts."""

Z95 = 1.959963984540054
"""The 97.5 % quantile of the standard normal distribution: half-width of a 95 % interval in
standard errors."""


@dataclass(frozen=True)
class Estimate:
    """The fitted floor (:func:`estimate`).

    Attributes
    ----------
    keys : tuple of str
        The estimated keys (``terrain.<key>``).
    values, file_values : numpy.ndarray
        Estimated and model-file values, shape (p,), units of ``[terrain]``.
    std : numpy.ndarray
        Standard errors, shape (p,): of the posterior with the prior, or of the log alone
        without it (``inf`` where the log does not determine a key; NaN where the covariance
        is not defined, :func:`chs_ocp.estimate.report.covariance`).
    correlation : numpy.ndarray
        Correlation matrix of the estimate, shape (p, p) (NaN rows for keys the log does not
        determine, without the prior).
    identifiability : Identifiability
        What the log alone determines.
    at_bound : tuple of bool
        Keys whose estimate lies on its plausible range's bound (their standard errors are
        those of an interior optimum and understate the uncertainty on the bound's side).
    fit : Fit
        The solve: node states, status, iterations, time.
    problem : EstimationProblem
        The program (for residuals and re-use).
    log : RunLog
        The log fitted (without the leading standstill with ``skip_rest``).
    options : EstimationOptions
    residual_rms : dict of str to float
        RMS of every channel's residual, in its own unit (m, rad).
    noise_ratio : float
        ``sqrt(2 cost_meas / dof)``: the residuals against the declared noise (about 1 if
        the noise levels are right and the model fits; well above 1: a misfit, or noise
        larger than declared).
    """

    keys: tuple[str, ...]
    values: np.ndarray
    file_values: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    identifiability: Identifiability
    at_bound: tuple[bool, ...]
    fit: Fit
    problem: EstimationProblem
    log: RunLog
    options: EstimationOptions
    residual_rms: dict[str, float]
    noise_ratio: float

    @property
    def success(self) -> bool:
        """Whether the solve converged."""
        return self.fit.success

    def interval(self, k: int) -> tuple[float, float]:
        """The 95 % interval of key ``k``."""
        half = Z95 * float(self.std[k])
        return float(self.values[k]) - half, float(self.values[k]) + half

    def overrides(self) -> dict[str, float]:
        """``{"terrain.mu_y": value, ...}``: the estimate as model overrides."""
        return {k: float(v) for k, v in zip(self.keys, self.values, strict=True)}

    def residuals(self) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """Times (M + 1,), residuals (M + 1, m) in the channels' units, and channel names."""
        problem = self.problem
        return (self.log.t[problem.nodes], channel_residuals(problem, self.fit.w),
                problem.channels)


def estimate(model: Model, log: RunLog, options: EstimationOptions,
             theta0: np.ndarray | None = None) -> Estimate:
    """Fit ``options.keys`` of ``model`` to ``log``.

    Parameters
    ----------
    model : Model
        The model of the model file: its values are the start and the prior's centre.
    log : RunLog
        The logged run.
    options : EstimationOptions
    theta0 : numpy.ndarray, optional
        Start values of the keys (default: the model file's).

    Returns
    -------
    Estimate
        Also when the solve did not converge (``success`` False, ``fit.status`` says why).
    """
    if options.skip_rest:
        log = log.moving(3.0 * options.sigma_position + REST_DISTANCE)
    problem = build_problem(model, log, options)
    fit = solve(problem, model, log, theta0)
    if problem.method == "rk4" and fit.success:  # steps chosen at the file's floor
        nodes = problem.nodes
        needed = rk4_substeps(dynamics_at(model, options, fit.theta), fit.x,
                              log.u[np.minimum(nodes, log.u.shape[0] - 1)],
                              float(np.max(np.diff(log.t))))
        if needed > 4 * problem.substeps:  # rho h > 1 on the fitted floor: again, finer
            problem = build_problem(model, log, options, fit.theta)
            fit = solve(problem, model, log, fit.theta)
    scales = problem.theta_scales
    cov_prior = covariance(problem, fit)
    ident = identifiability(options.keys, cov_prior, scales)
    cov = cov_prior if options.prior else np.linalg.pinv(ident.log_information)
    unknown = ~np.isfinite(ident.data_std) & (not options.prior)
    cov[unknown, :] = cov[:, unknown] = np.nan  # the log alone does not determine them
    std = np.where(unknown, np.inf, np.sqrt(np.clip(np.diag(cov), 0.0, None)) * scales)
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    span = problem.bounds[:, 1] - problem.bounds[:, 0]
    at_bound = tuple(bool(min(abs(v - lo), abs(hi - v)) <= 1e-6 * s)
                     for v, (lo, hi), s in zip(fit.theta, problem.bounds, span, strict=True))
    physical = channel_residuals(problem, fit.w)
    rms = {name: float(np.sqrt(np.mean(physical[:, k] ** 2)))
           for k, name in enumerate(problem.channels)}
    weighted = physical / problem.sigmas
    dof = max(1, problem.n_measurements - problem.nx - problem.n_theta)
    return Estimate(keys=options.keys, values=fit.theta, file_values=problem.theta_file,
                    std=std, correlation=correlation, identifiability=ident,
                    at_bound=at_bound, fit=fit, problem=problem, log=log, options=options,
                    residual_rms=rms,
                    noise_ratio=math.sqrt(float(np.sum(weighted**2)) / dof))


def channel_residuals(problem: EstimationProblem, w: np.ndarray) -> np.ndarray:
    """Measured minus fitted at every node (M + 1, m), in the channels' units (m, rad)."""
    r = np.asarray(problem.residuals(w, problem.data), dtype=float).ravel()
    r = r[: problem.n_measurements]
    return r.reshape(-1, len(problem.channels)) * problem.sigmas
