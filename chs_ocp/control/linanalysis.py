"""Analysis of a linear model: ZOH discretization, controllability, poles, key transfers.

The functions take a python-control ``StateSpace`` (e.g. of
:func:`chs_ocp.control.linearize.path_error_model`): :func:`discretize` (zero-order hold,
as the simulator holds its inputs), :func:`controllability` (PBH test and Gramian),
:func:`stability` (poles and damping), :func:`key_transfers` (track-speed difference of one
MBC to its yaw rate and lateral offset) and their Bode and step plots
(:func:`plot_key_transfers`).
"""

from __future__ import annotations

import os
from pathlib import Path

import control
import numpy as np
import scipy.linalg

__all__ = ["controllability", "discretize", "key_transfers", "plot_key_transfers", "stability"]


def discretize(sys: control.StateSpace, dt: float) -> control.StateSpace:
    """Zero-order-hold discretization (the input is held over ``dt``, as in the simulator).

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time system.
    dt : float
        Sample time [s].

    Returns
    -------
    control.StateSpace
        Discrete-time system with the same labels, named ``<name>_zoh``.
    """
    return control.sample_system(sys, dt, method="zoh", name=f"{sys.name}_zoh")


def controllability(sys: control.StateSpace, tol: float = 1e-9) -> dict:
    """Controllability by the PBH test, and the Gramian when the system is stable.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time system (n states, m inputs).
    tol : float
        A mode is uncontrollable when ``sigma_min([A - lambda I, B]) <= tol * ||[A, B]||``.

    Returns
    -------
    dict
        ``n``; ``rank`` (n minus the uncontrollable modes: per distinct eigenvalue, ``n -
        rank [A - lambda I, B]``, at most its multiplicity); ``uncontrollable`` (their
        eigenvalues as ``[re, im]``, repeated by that count); ``min_pbh`` (smallest relative
        PBH singular value, a distance to uncontrollability); ``gramian_eigenvalues`` (of the
        infinite-horizon Gramian ``A W + W A' + B B' = 0``, ascending) or None if ``A`` is not
        Hurwitz (integrators of the path coordinates).
    """
    a, b = np.asarray(sys.A), np.asarray(sys.B)
    n = a.shape[0]
    scale = np.linalg.norm(np.hstack([a, b]), 2)
    eig = np.linalg.eigvals(a)
    clusters: list[complex] = []  # numerically repeated eigenvalues counted once
    for lam in eig:
        if all(abs(lam - c) > 1e-8 * scale for c in clusters):
            clusters.append(lam)
    uncontrollable, pbh = [], []
    for lam in clusters:
        sv = np.linalg.svd(np.hstack([a - lam * np.eye(n), b]), compute_uv=False) / scale
        pbh.append(sv[-1])
        multiplicity = int(np.sum(np.abs(eig - lam) <= 1e-8 * scale))
        lost = min(int(np.sum(sv <= tol)), multiplicity)  # n - rank [A - lambda I, B]
        uncontrollable += [[float(lam.real), float(lam.imag)]] * lost
    gram = None
    if np.all(eig.real < -tol * scale):
        w = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
        gram = np.sort(np.linalg.eigvalsh(0.5 * (w + w.T))).tolist()
    return {
        "n": n,
        "rank": int(n - len(uncontrollable)),
        "uncontrollable": uncontrollable,
        "min_pbh": float(min(pbh)),
        "gramian_eigenvalues": gram,
    }


def stability(sys: control.StateSpace) -> dict:
    """Poles, their damping, and whether the system is (marginally) stable.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous- or discrete-time system.

    Returns
    -------
    dict
        ``poles`` as ``[re, im]`` [1/s, or z-plane for a discrete system], sorted by real
        part; ``damping`` and ``natural_frequency`` [rad/s] (``control.damp``);
        ``max_real`` (continuous) or ``max_abs`` (discrete); ``stable``: all poles strictly
        inside the stability region.
    """
    poles = sys.poles()
    order = np.argsort(poles.real)
    wn, zeta, _ = control.damp(sys, doprint=False)
    out = {
        "poles": [[float(p.real), float(p.imag)] for p in poles[order]],
        "damping": [float(v) for v in np.asarray(zeta)[order]],
        "natural_frequency": [float(v) for v in np.asarray(wn)[order]],
    }
    if sys.isdtime():
        out["max_abs"] = float(np.max(np.abs(poles)))
        out["stable"] = out["max_abs"] < 1.0
    else:
        out["max_real"] = float(np.max(poles.real))
        out["stable"] = out["max_real"] < 0.0
    return out


def key_transfers(sys: control.StateSpace, mbc: int = 1) -> control.StateSpace:
    """Track-speed difference of one MBC to its yaw rate and lateral offset.

    Parameters
    ----------
    sys : control.StateSpace
        :func:`chs_ocp.control.linearize.path_error_model` (any outputs).
    mbc : int
        1-based MBC index.

    Returns
    -------
    control.StateSpace
        Input ``dV_i`` (``VtR_i += dV/2``, ``VtL_i -= dV/2``) [m/s]; outputs ``omega_i``
        [rad/s] and ``ey_i`` [m].
    """
    names = list(sys.state_labels)
    b = np.asarray(sys.B)
    right, left = (list(sys.input_labels).index(f"Vt{k}_{mbc}") for k in ("R", "L"))
    rows = [names.index(f"omega_{mbc}"), names.index(f"ey_{mbc}")]
    return control.ss(sys.A, 0.5 * (b[:, [right]] - b[:, [left]]), np.eye(len(names))[rows],
                      0, states=names, inputs=[f"dV_{mbc}"],
                      outputs=[f"omega_{mbc}", f"ey_{mbc}"], name=f"{sys.name}_dV{mbc}")


def plot_key_transfers(sys: control.StateSpace, out_dir: str | os.PathLike, stem: str,
                       t_step: float = 10.0) -> list[Path]:
    """Bode and step plots (PNG) of :func:`key_transfers` of MBC 1.

    Parameters
    ----------
    sys : control.StateSpace
        :func:`chs_ocp.control.linearize.path_error_model`.
    out_dir : str or path-like
        Directory of the PNG files.
    stem : str
        File name prefix.
    t_step : float
        Step-response horizon [s].

    Returns
    -------
    list of Path
        ``<stem>_bode.png`` and ``<stem>_step.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = key_transfers(sys)
    omega = np.logspace(-3, 3, 600)
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for k, label in enumerate(("omega_1 [rad/s]", "ey_1 [m]")):
        resp = control.frequency_response(key[k, 0], omega)
        mag, phase = np.abs(resp.complex).ravel(), np.unwrap(np.angle(resp.complex).ravel())
        axes[0].loglog(omega, mag, label=f"dV_1 -> {label}")
        axes[1].semilogx(omega, np.degrees(phase), label=f"dV_1 -> {label}")
    axes[0].set_ylabel("magnitude [per m/s]")
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_xlabel("frequency [rad/s]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_title(f"{sys.name}: track-speed difference of MBC 1")
    bode = out / f"{stem}_bode.png"
    fig.savefig(bode, dpi=110, bbox_inches="tight")
    plt.close(fig)
    t = np.linspace(0.0, t_step, 1001)
    resp = control.forced_response(key, t, 0.01 * np.ones_like(t))
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for k, label in enumerate(("omega_1 [rad/s]", "ey_1 [m]")):
        axes[k].plot(t, resp.outputs[k])
        axes[k].set_ylabel(label)
        axes[k].grid(True, alpha=0.3)
    axes[0].set_title(f"{sys.name}: response to a 0.01 m/s step of dV_1 (linear)")
    axes[1].set_xlabel("t [s]")
    step = out / f"{stem}_step.png"
    fig.savefig(step, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [bode, step]
