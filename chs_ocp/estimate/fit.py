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
from chs_ocp.estimate.problem import EstimationProblem, Fit, build_problem, solve
from chs_ocp.estimate.report import Identifiability, covariance, identifiability
from chs_ocp.physics.model import Model

__all__ = ["REST_DISTANCE", "Z95", "Estimate", "estimate"]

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
        without it (``inf`` where the log does not determine a key).
    correlation : numpy.ndarray
        Correlation matrix of the estimate, shape (p, p).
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
        r = np.asarray(problem.residuals(self.fit.w), dtype=float).ravel()
        m = len(problem.channels)
        weighted = r[: problem.n_measurements].reshape(-1, m)
        return (self.log.t[problem.nodes], weighted * problem.sigmas, problem.channels)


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
    scales = problem.theta_scales
    cov_prior = covariance(problem, fit, with_prior=True)
    ident = identifiability(options.keys, cov_prior, scales)
    if options.prior:
        cov = cov_prior
    else:
        info = np.linalg.inv(cov_prior) - np.eye(len(options.keys))
        cov = (np.linalg.inv(info) if np.all(np.isfinite(ident.data_std))
               else np.diag(ident.data_std**2))
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * scales
    std = np.where(np.isfinite(ident.data_std) | options.prior, std, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
        correlation = np.where(norm > 0, cov / norm, np.nan)
    span = problem.bounds[:, 1] - problem.bounds[:, 0]
    at_bound = tuple(bool(min(abs(v - lo), abs(hi - v)) <= 1e-6 * s)
                     for v, (lo, hi), s in zip(fit.theta, problem.bounds, span, strict=True))
    r = np.asarray(problem.residuals(fit.w), dtype=float).ravel()[: problem.n_measurements]
    m = len(problem.channels)
    physical = r.reshape(-1, m) * problem.sigmas
    rms = {name: float(np.sqrt(np.mean(physical[:, k] ** 2)))
           for k, name in enumerate(problem.channels)}
    dof = max(1, problem.n_measurements - problem.nx - problem.n_theta)
    return Estimate(keys=options.keys, values=fit.theta, file_values=problem.theta_file,
                    std=std, correlation=correlation, identifiability=ident,
                    at_bound=at_bound, fit=fit, problem=problem, log=log, options=options,
                    residual_rms=rms, noise_ratio=math.sqrt(float(r @ r) / dof))
