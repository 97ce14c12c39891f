"""Decisions that use the uncertainty, and whether the room kept their promise.

**Decision rule** ``"risk"``: of the posterior draws (at most
``max_candidates``), apply the most probable (the smallest misfit of the whole
objective) among those that keep the constraint on a *fresh* set of
scenarios (a validation draw, so the choice is not scored on the scenarios it
was fitted to): every step's predicted violation probability at most ε
(chance), or simply the most probable (CVaR, whose term is in the misfit).
When no draw keeps it, the one that comes closest. A whole trajectory is
applied, not a per-step summary that no draw planned.

:func:`violation_frequency` scores the promise where it counts, on the
plant's room temperature, with a tolerance (:func:`promise_check`) that
counts correlated neighbouring steps once.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.control.risk import RiskSpec, make_scenarios
from bayes_ccr.control.rollout import rollout

if TYPE_CHECKING:
    from bayes_ccr.control.problem import ControlProblem

__all__ = [
    "LeadErrorCalibration",
    "choose_draw",
    "conformal_promise",
    "conformal_rank",
    "promise_check",
    "promised_probability",
    "scenario_fan",
    "violation_frequency",
    "violation_probability",
]


def violation_probability(
    T: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike
) -> np.ndarray:
    """Per-step fraction of temperature paths (n_paths, horizon) outside the band."""
    a = np.asarray(T, dtype=float)
    return ((a < np.asarray(lower)) | (a > np.asarray(upper))).mean(axis=0)


def choose_draw(
    problem: ControlProblem,
    theta: npt.ArrayLike,
    seed: int | np.random.Generator | None = None,
) -> tuple[int, dict[str, Any]]:
    """The ``"risk"`` decision rule: which posterior draw to apply (module doc).

    Each candidate is scored by the problem's own misfit, ½ Σ ((Y - d)/σ)²
    (the negative log posterior up to a constant), on a *fresh* set of
    scenarios; of those whose chance hinges are all zero there (every step's
    predicted violation at most ε), the best-scoring is applied. Without one,
    the draw with the smallest largest hinge. A CVaR term is scored by the
    misfit alone (it is in it).

    Parameters
    ----------
    problem : ControlProblem with a ``risk``
    theta : array (n_draws, n_params)
        Posterior draws of the block controls.
    seed : int, Generator or None
        Draws the candidates (when there are more than ``max_candidates``)
        and the fresh validation scenarios.

    Returns
    -------
    index : int
        Row of ``theta`` to apply.
    info : dict
        ``n_candidates``, ``n_feasible`` (chance: hinges zero; CVaR: finite),
        the chosen draw's ``misfit``, ``max_hinge_k`` (chance) or ``cvar_kh``
        (CVaR), and its ``energy_cost``.
    """
    risk = problem.risk
    if risk is None:
        raise ValueError("the 'risk' decision rule needs a problem with a RiskSpec")
    th = np.asarray(theta, dtype=float)
    rng = np.random.default_rng(seed)
    n = th.shape[0]
    cand = np.arange(n)
    if n > risk.max_candidates:
        cand = np.sort(rng.choice(n, size=risk.max_candidates, replace=False))
    fresh = dataclasses.replace(
        problem, risk=risk.reseeded(int(rng.integers(2**31))), decision="median"
    )
    Y = fresh.forward(th[cand])
    r = (Y - fresh.observations()) / fresh.noise_std()
    misfit = 0.5 * (r * r).sum(axis=1)
    ok = np.isfinite(misfit)
    layout = fresh.residual_layout()
    info: dict[str, Any] = {"n_candidates": len(cand)}
    if risk.objective == "chance":
        hinge = np.concatenate(
            [Y[:, layout["risk_lower"]], Y[:, layout["risk_upper"]]], axis=1
        )
        worst = np.where(ok, hinge.max(axis=1), np.inf)
        feasible = ok & (worst <= 1e-9)
        if feasible.any():
            pick = int(np.flatnonzero(feasible)[np.argmin(misfit[feasible])])
        else:
            pick = int(np.argmin(worst))
        info.update(n_feasible=int(feasible.sum()), max_hinge_k=float(worst[pick]))
    else:
        pick = int(np.argmin(np.where(ok, misfit, np.inf)))
        c = Y[pick, layout["risk_cvar"]][0] ** 2 / (2 * risk.cvar_weight)
        info.update(n_feasible=int(ok.sum()), cvar_kh=float(c))
    info["misfit"] = float(misfit[pick])
    info["energy_cost"] = float(problem.energy_cost(th[cand[pick]])[0])
    return int(cand[pick]), info


def scenario_fan(
    plan: Any, *, n_scenarios: int = 16, seed: int = 0, summary: str | None = None
) -> dict[str, np.ndarray]:
    """Weather paths and the temperature paths they give under a plan's controls.

    The plan's own scenarios when its problem has a risk term, else
    ``n_scenarios`` drawn here; the controls are the plan's decision
    (``summary``, default the problem's ``decision``) at every step.

    Returns
    -------
    dict
        ``weather`` (S, horizon, E) and ``temperature`` (S, horizon) of the
        scenarios, ``mean_temperature`` (horizon,) of the mean path,
        ``controls`` (horizon, C), ``lower``, ``upper`` (horizon,),
        ``violation`` (horizon,) the fraction of scenarios outside the band.
    """
    problem = plan.problem
    sc = (
        problem.scenarios()
        if problem.risk is not None
        else make_scenarios(problem, RiskSpec(n_scenarios=n_scenarios, seed=seed))
    )
    h = problem.horizon
    u = np.stack([plan.control_at(j, summary) for j in range(h)])  # (h, C)
    U = np.broadcast_to(u, (sc.n + 1, *u.shape))
    f = np.asarray(problem.forecast, dtype=float)
    mean_path = f.mean(axis=0) if f.ndim == 3 else f
    res = rollout(
        problem.model,
        problem.spec,
        problem.hist,
        np.concatenate([mean_path[None, :h], sc.exog]),
        U,
        sample=False,
        with_var=False,
        innovations=np.vstack([np.zeros((1, h)), sc.innovations]),
    )
    lo, hi = problem.band_path
    return {
        "weather": sc.exog,
        "temperature": res.y[1:],
        "mean_temperature": res.y[0],
        "controls": u,
        "lower": lo,
        "upper": hi,
        "violation": violation_probability(res.y[1:], lo, hi),
    }


def promised_probability(
    T: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike, risk: RiskSpec
) -> tuple[np.ndarray, np.ndarray]:
    """What a chance constraint promises per step: P(too cold), P(too warm).

    From scenario temperatures ``T`` (S, L) of the applied controls, as the
    constraint reads them (:func:`bayes_ccr.control.risk.risk_residuals`):
    the Student-t predictive of a new draw, mean μ_t + bias_t, scale
    sqrt(s_t² + extra_t) sqrt(1 + 1/S) with the sensor's variance off s_t².
    Where the constraint binds these are ε; elsewhere below it. A term
    with conformal margins promises by its scores (:func:`conformal_promise`).
    """
    from scipy import stats

    if risk.lead_k_lower is not None:
        raise ValueError(
            "a risk term with conformal margins promises by its past errors: "
            "use conformal_promise(T, lower, upper, risk, scores)"
        )
    a = np.asarray(T, dtype=float)
    S, L = a.shape
    bias, extra = risk.correction(L)
    var = np.maximum(a.var(0, ddof=1) - risk.sensor_noise_std**2, 0.0) + extra
    scale = np.sqrt(var + 1e-12) * math.sqrt(1.0 + 1.0 / S)
    mu = a.mean(0) + bias
    p_lo = stats.t.cdf((np.asarray(lower, dtype=float) - mu) / scale, S - 1)
    p_hi = stats.t.sf((np.asarray(upper, dtype=float) - mu) / scale, S - 1)
    return p_lo, p_hi


def violation_frequency(
    room: npt.ArrayLike,
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    epsilon: float | None = None,
) -> dict[str, float | None]:
    """Realised frequency of steps outside the band, and its binomial tolerance.

    Violations of neighbouring steps are correlated, so the tolerance uses an
    effective number of independent steps, n_eff = n (1 - ρ₁)/(1 + ρ₁) with ρ₁
    the lag-1 autocorrelation of the violation indicator (an AR(1) reading;
    n_eff = n when it is not positive).

    Parameters
    ----------
    room, lower, upper : arrays (n_steps,)
        The room temperature the plant had and its comfort bounds.
    epsilon : float, optional
        The promised probability; the tolerance is two binomial standard
        errors at ``epsilon``, sqrt(ε(1 - ε)/n_eff).

    Returns
    -------
    dict
        ``frequency``, ``n_steps``, ``n_violations``, ``n_eff``, ``rho1`` and,
        with ``epsilon``, ``tolerance`` (2 standard errors, at least 0.02:
        the ±2 pp target) and ``calibrated`` (1.0 / 0.0).
    """
    y = np.asarray(room, dtype=float)
    v = ((y < np.asarray(lower)) | (y > np.asarray(upper))).astype(float)
    n = v.size
    if n < 2:
        raise ValueError("need at least 2 steps for a violation frequency")
    freq = float(v.mean())
    d = v - freq
    denom = float((d * d).sum())
    rho = float((d[1:] * d[:-1]).sum() / denom) if denom > 0 else 0.0
    n_eff = n * (1 - rho) / (1 + rho) if rho > 0 else float(n)
    out: dict[str, float | None] = {
        "frequency": freq,
        "n_steps": float(n),
        "n_violations": float(v.sum()),
        "n_eff": float(n_eff),
        "rho1": rho,
    }
    if epsilon is not None:
        out.update(promise_check(freq, epsilon, n_eff))
    return out


def promise_check(frequency: float, epsilon: float, n_eff: float) -> dict[str, float]:
    """Was "P(outside the band) <= ε" kept? The tolerance rule, in one place.

    Returns ``tolerance``, two binomial standard errors at ``epsilon`` over
    ``n_eff`` independent steps (at least 0.02: the ±2 pp target), and
    ``calibrated`` (1.0 when ``|frequency - epsilon| <= tolerance``, else 0.0).
    """
    tol = max(0.02, 2.0 * math.sqrt(epsilon * (1 - epsilon) / max(n_eff, 1.0)))
    return {"tolerance": tol, "calibrated": float(abs(frequency - epsilon) <= tol)}


class LeadErrorCalibration:
    """The chance constraint's online correction from the controller's own errors.

    The model was fitted on data that need not be this room's (a mismatched
    house, another season), so its scenarios can be off: on the campaign's
    mismatched houses the room sat 0.1 K from the scenario mean one step
    ahead and 0.6-0.8 K eight steps ahead (biased, and the spread too narrow,
    measured), and the constraint promised ε where the room left the band far
    more or less often. A closed loop sees those errors as it goes: each plan
    predicts the scenario mean μ_t and variance at its leads t = 1..L under
    the controls it applies, and the measurement t steps later gives the error
    e_t = y_{k+t} - μ_t. Only errors already measured enter: a plan made at
    step k uses lead t of an earlier plan k0 only when k0 + t <= k.

    **Gaussian** (``method="gaussian"``). From the errors of the last
    ``window`` plans at lead t (n_t of them), the next plan's constraint takes

        bias_t = mean(e_t),
        extra_t = max(var(e_t) (1 + 1/n_t) - mean(v_t), 0),

    with v_t the scenario variance (sensor included: e_t is measured) each of
    those plans predicted, so the bound becomes μ_t + bias_t ∓ k_ε
    sqrt(s_t² + extra_t): the scenarios' own spread, widened by what the past
    errors showed beyond it (the 1 + 1/n_t of a prediction interval for one
    new error when the bias is estimated from n_t). Before ``min_plans`` (3)
    errors at a lead there is no correction at it.

    **Conformal** (``method="conformal"``: no shape assumed). Each measured
    error is standardised by the prediction that was in force for it (the
    Gaussian correction of its plan, made from the errors before that plan;
    errors of leads no correction was in force for are left out: the first
    plans' raw errors, biased by several spreads on a mismatched model,
    would widen the margins for the rest of the window),

        z = (y_{k0+t} - μ_t - bias_t) / sqrt(v_t + extra_t),

    and the z of the last ``window`` plans are pooled over the leads (n of
    them: L per plan, so a small ε gets enough). With z_(1) <= ... <= z_(n)
    and j = floor(ε (n + 1)), the margins are c^lo = z_(j) and
    c^hi = z_(n+1-j), and the next plan's bound is μ_t + bias_t +
    c^lo sqrt(s_t² + extra_t) (c^hi above), s_t² the scenario variance with
    the sensor's. For a new error exchangeable with the past ones the rank
    argument of split-conformal prediction gives P(z < z_(j)) = j/(n + 1)
    <= ε, whatever the errors' distribution (heavy tails, skew); the room
    itself lacks the sensor's noise, so it is slightly safer than that.
    This needs j >= 1, i.e. n >= ceil(1/ε) - 1 errors (99 for ε = 0.01, 19
    for 0.05, 4 for 0.2), and at least ``min_plans`` plans' worth (min_plans
    L). **Before that** the plan uses the Gaussian correction (or none, the
    model's own Student-t bound, before ``min_plans`` errors), and its
    promise is that correction's, which is then *not* calibrated in the
    tails: :attr:`promised` records which correction each lead was under.
    The errors of one plan are correlated and the stream drifts, so
    exchangeability is an approximation; a window of recent plans is what
    keeps it close.

    Used by :class:`~bayes_ccr.control.mpc.CCRMPC` when its risk term is a
    chance constraint with ``calibrate=True``: :meth:`observe` every
    measurement, :meth:`record` every plan, :meth:`apply` to the next
    problem's risk term.
    """

    #: :attr:`promised` codes of the correction in force at a lead.
    NONE, GAUSSIAN, CONFORMAL = 0, 1, 2

    def __init__(
        self,
        lead_steps: int,
        window: int = 24,
        min_plans: int = 3,
        *,
        method: str = "gaussian",
        epsilon: float | None = None,
    ):
        from bayes_ccr.control.risk import CALIBRATIONS

        if not 2 <= min_plans <= window or lead_steps < 1:
            raise ValueError(
                "need lead_steps >= 1 and 2 <= min_plans <= window (a spread needs "
                f"two errors), got {lead_steps}, {min_plans}, {window}"
            )
        if method not in CALIBRATIONS:
            raise ValueError(
                f"method must be one of {', '.join(CALIBRATIONS)}, got {method!r}"
            )
        if method == "conformal" and (epsilon is None or not 0 < epsilon < 1):
            raise ValueError(
                f"a conformal correction needs epsilon in (0, 1), got {epsilon!r}"
            )
        self.lead_steps = int(lead_steps)
        self.window = int(window)
        self.min_plans = int(min_plans)
        self.method = method
        self.epsilon = epsilon
        #: (k, mean, var, bias, extra, corrected) of the recent plans, leads
        #: 1..L: the Gaussian correction in force, and where it was.
        self._plans: list[tuple[Any, ...]] = []
        self._y: dict[int, float] = {}
        #: (k, P(too cold), P(too warm), mode) at leads 1..L of every
        #: recorded plan: what its constraint promised for the controls it
        #: applied, and which correction was in force at each lead
        #: (:attr:`NONE`, :attr:`GAUSSIAN`, :attr:`CONFORMAL`).
        self.promised: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    @classmethod
    def for_risk(cls, risk: Any, horizon: int) -> LeadErrorCalibration | None:
        """A calibrator for ``risk`` (None: no risk term, CVaR, or calibrate off)."""
        if risk is None or risk.objective != "chance" or not risk.calibrate:
            return None
        return cls(
            risk.leads(horizon),
            window=risk.calibration_window,
            method=risk.calibration,
            epsilon=risk.epsilon,
        )

    def observe(self, k: int, y: float) -> None:
        """The measurement at step ``k``."""
        self._y[int(k)] = float(y)

    def record(self, k: int, plan: Any, summary: str | None = None) -> None:
        """Plan made at step ``k``: its scenario mean and variance at leads 1..L."""
        fan = scenario_fan(plan, summary=summary)
        T = np.asarray(fan["temperature"])[:, : self.lead_steps]
        risk = plan.problem.risk
        if risk is not None and risk.objective == "chance":
            L = self.lead_steps
            lo, hi = fan["lower"][:L], fan["upper"][:L]
            z = self.scores(k)
            if self.conformal_ready(z.size):
                p_lo, p_hi = conformal_promise(T, lo, hi, risk, z)
                mode = np.full(L, self.CONFORMAL)
            else:
                p_lo, p_hi = promised_probability(T, lo, hi, risk)
                mode = np.where(
                    self.correction(k)[2] >= self.min_plans, self.GAUSSIAN, self.NONE
                )
            self.promised.append((int(k), p_lo, p_hi, mode))
        self.record_moments(k, T.mean(0), T.var(0, ddof=1))

    def record_moments(self, k: int, mean: npt.ArrayLike, var: npt.ArrayLike) -> None:
        """What :meth:`record` keeps: the predicted mean and variance at leads 1..L.

        With the Gaussian correction in force at ``k`` (from the errors
        before it), which standardises the plan's errors for the conformal
        margins.
        """
        mu, v = np.asarray(mean, dtype=float), np.asarray(var, dtype=float)
        if mu.shape != (self.lead_steps,) or v.shape != (self.lead_steps,):
            raise ValueError(
                f"mean and var must have shape ({self.lead_steps},), "
                f"got {mu.shape} and {v.shape}"
            )
        bias, extra, n = self.correction(k)
        self._plans.append((int(k), mu, v, bias, extra, n >= self.min_plans))
        # Older plans than the window (plus the L still unmeasured) are not used.
        del self._plans[: -self.window - self.lead_steps]

    def _measured(self, k: int) -> list[tuple[int, int, float]]:
        """(plan index, lead, measurement) of the errors measured by step ``k``."""
        out = []
        for i, (k0, *_rest) in enumerate(self._plans):
            for t in range(1, self.lead_steps + 1):
                y = self._y.get(k0 + t)
                if k0 + t <= k and y is not None:
                    out.append((i, t, y))
        return out

    def correction(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bias, extra variance, n) per lead for a plan made at step ``k``."""
        L = self.lead_steps
        bias, extra, n = np.zeros(L), np.zeros(L), np.zeros(L, dtype=int)
        for t in range(1, L + 1):
            e, v = [], []
            for k0, mu, var, *_ in reversed(self._plans):
                y = self._y.get(k0 + t)
                if k0 + t > k or y is None:
                    continue
                e.append(y - mu[t - 1])
                v.append(var[t - 1])
                if len(e) == self.window:
                    break
            n[t - 1] = len(e)
            if len(e) >= self.min_plans:
                ea = np.asarray(e)
                bias[t - 1] = ea.mean()
                spread = ea.var(ddof=1) * (1 + 1 / len(e))
                extra[t - 1] = max(spread - float(np.mean(v)), 0.0)
        return bias, extra, n

    def scores(self, k: int) -> np.ndarray:
        """Sorted standardised errors (class doc) measured by step ``k``, pooled.

        Of the last ``window`` plans with a measured lead.
        """
        got = self._measured(k)
        first = min(sorted({i for i, _, _ in got})[-self.window :], default=0)
        z = []
        for i, t, y in got:
            _k0, mu, var, b, x, on = self._plans[i]
            if i < first or not on[t - 1]:
                continue
            z.append(
                (y - mu[t - 1] - b[t - 1]) / math.sqrt(var[t - 1] + x[t - 1] + 1e-12)
            )
        za = np.asarray(z, dtype=float)
        # A diverged prediction (non-finite moments) has no score.
        return np.sort(za[np.isfinite(za)])

    def conformal_ready(self, n: int) -> bool:
        """Enough errors for the conformal margins at ε (class doc)?"""
        if self.method != "conformal":
            return False
        assert self.epsilon is not None
        return (
            n >= self.min_plans * self.lead_steps
            and conformal_rank(self.epsilon, n) >= 1
        )

    def margins(self, k: int) -> tuple[float, float, int] | None:
        """(c^lo, c^hi, n) for a plan made at ``k``, or None before they apply."""
        z = self.scores(k)
        if not self.conformal_ready(z.size):
            return None
        assert self.epsilon is not None
        j = conformal_rank(self.epsilon, z.size)
        return float(z[j - 1]), float(z[z.size - j]), int(z.size)

    def apply(self, problem: ControlProblem, k: int) -> ControlProblem:
        """``problem`` with its risk term corrected from the errors before ``k``."""
        assert problem.risk is not None
        bias, extra, _ = self.correction(k)
        risk = problem.risk.corrected(bias, extra)
        m = self.margins(k)
        if m is not None:
            L = self.lead_steps
            risk = risk.with_margins(np.full(L, -m[0]), np.full(L, m[1]))
        return dataclasses.replace(problem, risk=risk)


def conformal_rank(epsilon: float, n: int) -> int:
    """j = floor(ε (n + 1)): the order statistic of n scores that bounds at ε.

    P(a new exchangeable score < z_(j)) = j / (n + 1) <= ε; 0 means too few.
    """
    return math.floor(epsilon * (n + 1) + 1e-9)


def conformal_promise(
    T: npt.ArrayLike,
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    risk: RiskSpec,
    scores: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """What a conformally corrected constraint promises per step (class doc).

    From scenario temperatures ``T`` (S, L) of the applied controls and the
    past standardised errors ``scores`` (n,): the rank of the band's edge
    among them, P(too cold) = #{z_i <= (lower - μ - bias)/sd} / (n + 1) and
    P(too warm) = #{z_i >= (upper - μ - bias)/sd} / (n + 1), with
    sd = sqrt(s² + extra) (the sensor's variance kept, as the margins).
    On the bound this is j/(n + 1), the margins' own level.
    """
    a = np.asarray(T, dtype=float)
    z = np.sort(np.asarray(scores, dtype=float))
    bias, extra = risk.correction(a.shape[1])
    sd = np.sqrt(a.var(0, ddof=1) + extra + 1e-12)
    mu = a.mean(0) + bias
    c_lo = (np.asarray(lower, dtype=float) - mu) / sd
    c_hi = (np.asarray(upper, dtype=float) - mu) / sd
    n1 = z.size + 1
    # An edge on the bound counts its order statistic (rounding aside: 1e-9 sd).
    p_lo = np.searchsorted(z, c_lo + 1e-9, side="right") / n1
    p_hi = (z.size - np.searchsorted(z, c_hi - 1e-9, side="left")) / n1
    return p_lo, p_hi
