"""One program of the NMPC with its last good plan, and the warm start made from that plan.

Centralized, the controller has one agent; decentralized, one per MBC. Every period an agent
shifts its plan by the periods since it was made (the last row repeated), re-anchors the poses
at the measured state and rolls the tail out through the prediction (kinematics or dynamics)
(:meth:`Agent.guess`); after a fresh plan its multipliers are shifted one node on as well
(:meth:`Agent.warm_start`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chs_ocp.mpc.program import NlpLayout, Prediction

__all__ = ["Agent"]


def _advance(rows: np.ndarray, k: int) -> np.ndarray:
    """``rows`` advanced by ``k >= 1`` rows (the last row repeated at the end)."""
    k = min(k, len(rows))
    return np.concatenate([rows[k:], np.repeat(rows[-1:], k, axis=0)])


@dataclass
class Agent:
    """One program, its last good plan and its warm start (centralized: one agent).

    ``age`` counts the periods since the plan was made (0: this period's solve).
    """

    layout: NlpLayout
    prediction: Prediction
    cols_q: np.ndarray
    cols_u: np.ndarray
    plan_q: np.ndarray | None = None
    plan_u: np.ndarray | None = None
    plan_c: np.ndarray | None = None
    plan_slack: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    age: int = 0

    def forget(self) -> None:
        """Drop the plan and the multipliers (a new run)."""
        self.plan_q = self.plan_u = self.plan_c = self.plan_slack = None
        self.lam_x = self.lam_g = None
        self.age = 0

    def guess(self, q: np.ndarray, u_ff: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """Its plan advanced to now (node states re-anchored at ``q``, the tail rolled out) or
        the feed-forward rolled out: node states (K+1, n_state), inputs (K, 2F) and the
        stages' extra variables (K, n_extra)."""
        predict = self.prediction
        if self.plan_q is None:
            u = u_ff
            states = np.empty((len(u) + 1, q.size))
            states[0], first = q, 1
            extra = np.empty((len(u), predict.n_extra))
        else:
            shift = self.age + 1
            u = _advance(self.plan_u, shift)
            states = _advance(self.plan_q, shift)
            extra = _advance(self.plan_c, shift)
            states[0], first = q, max(1, len(states) - shift)
        for k in range(first, len(states)):
            states[k] = predict.rollout(states[k - 1], u[k - 1])
        for k in range(first - 1, len(u)):  # the stages rolled out
            extra[k] = predict.extra_guess(states[k], u[k], states[k + 1])
        return states, u, extra

    def warm_start(self, guess_q: np.ndarray, guess_u: np.ndarray, guess_c: np.ndarray,
                   u_prev: np.ndarray) -> dict:
        """Primal (and, after a fresh plan, dual) warm start of the program (``u_prev``: the
        input applied last)."""
        layout = self.layout
        slack = (np.zeros(layout.variables.shapes["slack"]) if self.plan_slack is None
                 else _advance(self.plan_slack, self.age + 1))
        start = {"x0": layout.variables.pack(q=guess_q, v=np.vstack([u_prev, guess_u]),
                                             u=guess_u, c=guess_c, slack=slack),
                 "lam_x0": None, "lam_g0": None}
        if self.lam_x is not None and self.age == 0:  # multipliers one node on
            lam = self.lam_x.copy()
            for name in ("q", "v", "u", "c", "slack"):
                view = layout.variables.view(lam, name)
                view[...] = _advance(view, 1)
            start.update(lam_x0=lam, lam_g0=self.lam_g[layout.g_shift])
        return start
