"""Decisions that use the uncertainty: scenario rollouts, a chance constraint or CVaR.

Today's CCR-MPC plans on the *mean* rollout. With a :class:`RiskSpec` on a
:class:`~bayes_ccr.control.problem.ControlProblem`, every forward call also
rolls each member's controls through S **scenarios**: S weather sample paths
of the forecaster (cycled when it gave fewer than S, the mean path when it gave
none) × a draw of the model's predictive noise. A scenario's temperature obeys

    T_{s,t} = m(x_{s,t}) + σ_{s,t} z_{s,t},      z_{s,t} ~ N(0, 1) fixed,

with m the model's predictive mean fed back through the lags (so a draw's
error compounds along the horizon, as in a sampled rollout), σ_{s,t} the
model's predictive standard deviation along the nominal (mid-power) rollout of
that weather path, and z drawn once per problem (common random numbers). The
scenarios are therefore a smooth function of the controls, every forward call
sees the same ones, and the numpy adjoint (``rollout_mean_vjp``, batched over
the members × (S + 1) rows) and the torch path give their gradients. Two
approximations, stated: the model's noise enters as a Gaussian of the
mixture's variance (not its components), and its scale is taken along the
nominal path, not the planned one.

Comfort then becomes one of two risk terms over the first L steps of the
horizon (``lead_steps``, default 8 = 2 h at 15 min). The setpoint-tracking
term goes (``tracking=True`` keeps it beside the risk term); the comfort-band
term of the mean path stays, and alone governs the steps after L. Why not the
whole horizon: the model's noise compounds through its lags, so the open-loop
spread of the scenarios grows to about 2 K at 12 h on the default house
(measured), and a constraint on it would make the plan heat for risks that
feedback removes (the controller replans long before then, with new
measurements). The risk the applied controls commit to is that of the first
steps; L should cover at least the steps between plans.

**chance** (``objective="chance"``): P(T_t < lower_t) <= ε and
P(T_t > upper_t) <= ε at every step t <= L. From the S scenario temperatures
at step t (mean μ_t, standard deviation s_t) the ε-quantile of a *new* draw is
bounded by the Student-t prediction bound

    q^lo_t = μ_t - k_ε s_t,   q^hi_t = μ_t + k_ε s_t,
    k_ε = -t_{S-1}^{-1}(ε) · sqrt(1 + 1/S),

which holds with probability exactly ε for Gaussian scenarios, whatever S
(the estimation error of μ_t and s_t from S draws is in the t quantile and the
sqrt(1 + 1/S) factor; a plain Gaussian quantile would overshoot ε at S = 16).
The model was fitted to *measured* temperatures, so its noise includes the
sensor's, which the room temperature (what comfort is judged on) does not
have: s_t² is taken less the sensor's variance (``sensor_noise_std``, the
plant's 0.1 K), at least 0. Without that the constraint promised ε on the
measurement and the room left the band far less often (measured: 0 and 2 % of
steps at ε = 0.05 and 0.2 on the default house).
The constraint enters as the hinge residuals relu(lower_t - q^lo_t) and
relu(q^hi_t - upper_t) with noise σ_c (``softness``), so the posterior is

    p(u) ∝ exp(-w_E Σ price·P·Δt - ½ Σ_{t<=L} [relu(lo_t - q^lo_t)² +
                relu(q^hi_t - hi_t)²] / σ_c² - band - smoothness - guard),

a soft version of the chance-constrained problem: its mode violates the
constraint by about σ_c² × (the energy gradient) (below 0.01 K at
σ_c = 0.02 K). Without the tracking term nothing but the energy cost
concentrates this posterior, so a risk plan wants an energy weight w_E well
above the tracking plan's (the energy cost of a day is a few currency units:
at w_E = 1 the posterior would hardly prefer the cheaper of two plans). Since
the comfort band is much wider than the predictive spread, at most one side
binds at a step, and P(outside the band) <= ε there.

**CVaR** (``objective="cvar"``): the discomfort of scenario s is
D_s = Σ_{t<=L} (relu(lo_t - T_{s,t}) + relu(T_{s,t} - hi_t)) Δt in K·h (the
``tdis_tot`` of :mod:`bayes_ccr.plant.kpis`), and the risk term is
w_D · CVaR_α(D) with w_D the price of a K·h (``cvar_weight``): the mean of the
worst (1 - α) S scenarios (the sorted form, exact for the empirical
distribution, so no Rockafellar-Uryasev auxiliary variable enters the
posterior). Its residual is sqrt(2 w_D CVaR_α), like the energy term's.

**Online correction** (chance constraint, ``calibrate=True``, in a closed
loop). The model may have been fitted on another room (the campaign's
mismatched houses): its scenarios were then off the room by far more than
their spread, biased by 0.1 K one step ahead and 0.6-0.8 K eight steps
ahead (measured), and the constraint promised ε where the room left the band
on 4 % of steps (ε = 0.01) or on 64 % of the steps where it bound
(ε = 0.2). The loop sees those errors: with bias_t and extra_t, the mean and
excess variance of its past errors y_{k+t} - μ_t at lead t beyond the
spread the scenarios predicted
(:class:`~bayes_ccr.control.decisions.LeadErrorCalibration`, past data
only), the bound becomes

    q^lo_t = μ_t + bias_t - k_ε sqrt(s_t² + extra_t),

(q^hi_t likewise), through the same hinge rows and adjoint.

That correction assumes the errors are Gaussian in shape, and they are not:
on the campaign's 40 house-windows its constraint realised 0.033 too-cold
where it promised 0.010 and 0.057 where it promised 0.178 (heavy tails:
too many violations at small ε, too few at large). ``calibration=
"conformal"`` takes the margin from the errors themselves: the
(finite-sample) ε and 1 - ε order statistics c^lo, c^hi of the past
standardised errors, pooled over the leads,
(:class:`~bayes_ccr.control.decisions.LeadErrorCalibration`), and the bound

    q^lo_t = μ_t + bias_t + c^lo sqrt(v_t + extra_t),

(q^hi_t with c^hi), with v_t the scenario variance *with* the sensor's (the
errors are measured, so the margin is one for the measurement: slightly
wider than the room's needs). Until there are enough past errors for the
requested ε, the Gaussian correction stands in. The margins enter as
per-lead factors (``lead_k_lower``, ``lead_k_upper``: q^lo = μ + bias -
k^lo sd, q^hi = μ + bias + k^hi sd), through the same hinge rows and
adjoint.

Both are residuals with unit (or σ_c) pseudo-observations, so the ensemble
smoothers (residuals), the samplers (the potential) and the optimisers target
the same posterior. A Laplace approximation *without* a correction cannot
honour an active one-sided constraint (its Gaussian at the mode puts about
half its mass past it) and is refused (:data:`RISK_REFUSED`).

The decision rule that uses these terms is in :mod:`bayes_ccr.control.decisions`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.control.methods import method_parameters
from bayes_ccr.control.objective import NP, TorchOps, band_excess, band_slope

if TYPE_CHECKING:
    from bayes_ccr.control.problem import ControlProblem

__all__ = [
    "CALIBRATIONS",
    "DECISIONS",
    "RISK_OBJECTIVES",
    "RISK_REFUSED",
    "RiskSpec",
    "Scenarios",
    "check_decision",
    "check_method",
    "make_scenarios",
    "prediction_factor",
    "risk_noise",
    "risk_residuals",
    "risk_vjp",
]

#: Decision rules: what of the control posterior is applied.
DECISIONS = ("median", "mean", "map", "risk")

#: Risk terms a RiskSpec may put in the objective.
RISK_OBJECTIVES = ("chance", "cvar")

#: Shapes the online correction of a chance constraint may assume (module doc).
CALIBRATIONS = ("gaussian", "conformal")

#: (method, setting, value) combinations that cannot honour a risk term.
RISK_REFUSED = (("laplace", "correction", None),)


@dataclass(frozen=True)
class RiskSpec:
    """A risk term in the control objective (see the module docstring).

    Parameters
    ----------
    objective : {"chance", "cvar"}
    epsilon : float in (0, 1)
        Chance constraint: the allowed probability of leaving the comfort band
        at each step (per side).
    alpha : float in (0, 1)
        CVaR level: the mean of the worst ``1 - alpha`` of the scenarios.
    n_scenarios : int >= 4
        S, scenario rollouts per member (weather paths × model noise draws).
    cvar_weight : float > 0
        w_D, currency per K·h of discomfort in the CVaR term.
    tracking : bool
        Keep the setpoint-tracking term of the mean path beside the risk term.
    lead_steps : int >= 1 or None
        L, the steps from the origin the risk term covers (module docstring);
        None: the whole horizon. Cut to the horizon when longer.
    sensor_noise_std : float >= 0
        The sensor's noise (K), which the model's predictive (fitted to
        measurements) includes but the room temperature does not: its
        variance comes off the scenario spread of the chance constraint
        (module docstring). The plant's ``Scenario.noise_std``.
    softness : float > 0
        Noise (K) of the chance hinge rows: how soft the constraint's wall is.
        The mode overshoots it by about softness² × the energy gradient, so it
        is far below the band's ``band_std`` (the energy weight of a risk plan
        is larger than a tracking plan's: nothing else concentrates it).
    seed : int
        Draws the scenarios (which weather paths, the noise z).
    max_candidates : int >= 1
        Posterior draws the ``"risk"`` decision rule scores.
    calibrate : bool
        In a closed loop, correct the chance constraint from the controller's
        own past errors at each lead
        (:class:`~bayes_ccr.control.decisions.LeadErrorCalibration`).
    calibration_window : int >= 2
        Plans whose errors that correction uses (the most recent).
    calibration : {"conformal", "gaussian"}
        The shape that correction assumes: none (the default: the empirical
        quantile of the past standardised errors, pooled over the leads; the
        Gaussian until there are enough of them for ε), or a Gaussian of the
        errors' mean and variance at each lead. Module docstring.
    lead_bias, lead_extra_var : tuple of float or None
        The correction in force, per lead (set by the loop, or by hand): the
        scenario mean is shifted by ``lead_bias`` and ``lead_extra_var`` is
        added to the scenario variance before the bound is taken (module
        docstring). None: no correction.
    lead_k_lower, lead_k_upper : tuple of float or None
        Distribution-free margins in force, per lead (set by the loop's
        conformal correction): the bound is μ + bias - k^lo sd and
        μ + bias + k^hi sd with sd the scenario spread *with* the sensor's
        variance, in place of the Student-t factor k_ε. They need
        ``lead_bias`` / ``lead_extra_var`` of the same length. None: k_ε.
    """

    objective: str = "chance"
    epsilon: float = 0.05
    alpha: float = 0.9
    n_scenarios: int = 16
    cvar_weight: float = 1.0
    tracking: bool = False
    lead_steps: int | None = 8
    sensor_noise_std: float = 0.0
    softness: float = 0.02
    seed: int = 0
    max_candidates: int = 100
    calibrate: bool = True
    calibration_window: int = 24
    lead_bias: tuple[float, ...] | None = None
    lead_extra_var: tuple[float, ...] | None = None
    calibration: str = "conformal"
    lead_k_lower: tuple[float, ...] | None = None
    lead_k_upper: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.objective not in RISK_OBJECTIVES:
            raise ValueError(
                f"risk objective must be one of {', '.join(RISK_OBJECTIVES)}, "
                f"got {self.objective!r}"
            )
        for name in ("epsilon", "alpha"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < 1:
                raise ValueError(f"{name} must lie in (0, 1), got {v!r}")
        s = self.n_scenarios
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 4:
            raise ValueError(f"n_scenarios must be an integer >= 4, got {s!r}")
        for name in ("cvar_weight", "softness"):
            w = getattr(self, name)
            if not (isinstance(w, int | float) and math.isfinite(w) and w > 0):
                raise ValueError(f"{name} must be positive and finite, got {w!r}")
        n = self.sensor_noise_std
        if not (isinstance(n, int | float) and math.isfinite(n) and n >= 0):
            raise ValueError(f"sensor_noise_std must be finite and >= 0, got {n!r}")
        m = self.max_candidates
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
            raise ValueError(f"max_candidates must be an integer >= 1, got {m!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        L = self.lead_steps
        if L is not None and (
            isinstance(L, bool) or not isinstance(L, int | np.integer) or L < 1
        ):
            raise ValueError(f"lead_steps must be an integer >= 1 or None, got {L!r}")
        if not isinstance(self.calibrate, bool):
            raise ValueError(f"calibrate must be True or False, got {self.calibrate!r}")
        w = self.calibration_window
        if isinstance(w, bool) or not isinstance(w, int | np.integer) or w < 2:
            raise ValueError(f"calibration_window must be an integer >= 2, got {w!r}")
        for name in ("lead_bias", "lead_extra_var"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.ndim != 1 or a.size < 1 or not np.isfinite(a).all():
                raise ValueError(f"{name} must be a finite 1-d sequence, got {v!r}")
            if name == "lead_extra_var" and (a < 0).any():
                raise ValueError(f"lead_extra_var must be >= 0, got {v!r}")
        if (self.lead_bias is None) != (self.lead_extra_var is None) or (
            self.lead_bias is not None
            and len(self.lead_bias) != len(self.lead_extra_var or ())
        ):
            raise ValueError(
                "lead_bias and lead_extra_var come together, one value per lead"
            )
        if self.calibration not in CALIBRATIONS:
            raise ValueError(
                f"calibration must be one of {', '.join(CALIBRATIONS)}, "
                f"got {self.calibration!r}"
            )
        ks = (self.lead_k_lower, self.lead_k_upper)
        for name, v in zip(("lead_k_lower", "lead_k_upper"), ks, strict=True):
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.ndim != 1 or a.size < 1 or not np.isfinite(a).all():
                raise ValueError(f"{name} must be a finite 1-d sequence, got {v!r}")
        if (ks[0] is None) != (ks[1] is None) or (
            ks[0] is not None
            and not (len(ks[0]) == len(ks[1] or ()) == len(self.lead_bias or ()))
        ):
            raise ValueError(
                "lead_k_lower and lead_k_upper come together, with lead_bias and "
                "lead_extra_var, one value per lead"
            )

    def leads(self, horizon: int) -> int:
        """L cut to the horizon."""
        return horizon if self.lead_steps is None else min(self.lead_steps, horizon)

    def reseeded(self, seed: int) -> RiskSpec:
        """The same risk term with other scenarios."""
        return dataclasses.replace(self, seed=int(seed))

    def corrected(self, bias: npt.ArrayLike, extra_var: npt.ArrayLike) -> RiskSpec:
        """The same risk term with a per-lead error correction (module docstring)."""
        return dataclasses.replace(
            self,
            lead_bias=tuple(float(b) for b in np.ravel(bias)),
            lead_extra_var=tuple(float(v) for v in np.ravel(extra_var)),
        )

    def with_margins(self, k_lower: npt.ArrayLike, k_upper: npt.ArrayLike) -> RiskSpec:
        """A corrected term with distribution-free margins (module docstring)."""
        return dataclasses.replace(
            self,
            lead_k_lower=tuple(float(v) for v in np.ravel(k_lower)),
            lead_k_upper=tuple(float(v) for v in np.ravel(k_upper)),
        )

    def bound_factors(
        self, n_scenarios: int, n_leads: int
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """(k^lo, k^hi per lead, the variance taken off the scenario spread).

        The Student-t factor k_ε and the sensor's variance, or the margins in
        force and 0 (they were measured against measured errors).
        """
        if self.lead_k_lower is None or self.lead_k_upper is None:
            k = prediction_factor(self.epsilon, n_scenarios)
            return np.full(n_leads, k), np.full(n_leads, k), self.sensor_noise_std**2
        idx = np.minimum(np.arange(n_leads), len(self.lead_k_lower) - 1)
        return (
            np.asarray(self.lead_k_lower, dtype=float)[idx],
            np.asarray(self.lead_k_upper, dtype=float)[idx],
            0.0,
        )

    def correction(self, n_leads: int) -> tuple[np.ndarray, np.ndarray]:
        """(bias, extra variance) over the first ``n_leads`` leads, zeros if none.

        A correction shorter than ``n_leads`` repeats its last lead's values.
        """
        if self.lead_bias is None or self.lead_extra_var is None:
            return np.zeros(n_leads), np.zeros(n_leads)
        idx = np.minimum(np.arange(n_leads), len(self.lead_bias) - 1)
        return (
            np.asarray(self.lead_bias, dtype=float)[idx],
            np.asarray(self.lead_extra_var, dtype=float)[idx],
        )

    def layout(self, horizon: int) -> list[tuple[str, int]]:
        """Names and sizes of the risk rows of the forward output."""
        if self.objective == "chance":
            L = self.leads(horizon)
            return [("risk_lower", L), ("risk_upper", L)]
        return [("risk_cvar", 1)]


@dataclass(frozen=True)
class Scenarios:
    """The fixed scenarios of one control problem.

    Attributes
    ----------
    exog : ndarray (S, horizon, E)
        Weather path of each scenario.
    scale : ndarray (S, horizon)
        σ_{s,t}: the model's predictive std along the nominal rollout.
    innovations : ndarray (S, horizon)
        σ_{s,t} z_{s,t}, added to the mean at each step.
    paths : ndarray (S,)
        Index of each scenario's forecast sample path (-1: the one path given).
    """

    exog: np.ndarray
    scale: np.ndarray
    innovations: np.ndarray
    paths: np.ndarray

    @property
    def n(self) -> int:
        """S."""
        return int(self.exog.shape[0])


def check_decision(
    decision: str,
    risk: Any,
    *,
    name: str = "decision",
    needs: str = "a risk term (risk=RiskSpec(...))",
) -> None:
    """Refuse an unknown decision rule, or ``"risk"`` without a risk term.

    ``name`` and ``needs`` word the message for the caller's options (e.g.
    ``MPCSettings.summary``, or ``epsilon`` / ``cvar_alpha`` of a closed loop).
    """
    if risk is not None and not isinstance(risk, RiskSpec):
        raise ValueError(f"risk must be a RiskSpec or None, got {risk!r}")
    if decision not in DECISIONS:
        raise ValueError(
            f"{name} must be one of {', '.join(DECISIONS)}, got {decision!r}"
        )
    if decision == "risk" and risk is None:
        raise ValueError(f"{name} 'risk' needs {needs}")


def check_method(method: str, settings: dict[str, Any], risk: RiskSpec | None) -> None:
    """Refuse a risk term with a method that cannot honour it (module doc)."""
    if risk is None:
        return
    for name, key, value in RISK_REFUSED:
        if method != name:
            continue
        default = method_parameters(name)[key].default
        if settings.get(key, default) == value:
            raise ValueError(
                f"a {risk.objective} risk term cannot be honoured by {method} with "
                f"{key}={value!r}: its Gaussian at the mode puts about half its mass "
                "past an active constraint; use its correction ('imh') or another "
                "method (lm_ies, esmda, chees, nuts, random_walk)"
            )


def prediction_factor(epsilon: float, n: int) -> float:
    """k_ε: P(new draw < μ̂ - k ŝ) = ε for n Gaussian draws (module docstring)."""
    from scipy import stats

    return float(-stats.t.ppf(epsilon, n - 1) * math.sqrt(1.0 + 1.0 / n))


def make_scenarios(problem: ControlProblem, risk: RiskSpec | None = None) -> Scenarios:
    """Draw the S scenarios of ``problem`` (its own ``risk`` unless one is given)."""
    from bayes_ccr.control.rollout import rollout

    spec_r = problem.risk if risk is None else risk
    if spec_r is None:
        raise ValueError("make_scenarios needs a RiskSpec")
    rng = np.random.default_rng(spec_r.seed)
    S, h = spec_r.n_scenarios, problem.horizon
    f = np.asarray(problem.forecast, dtype=float)
    if f.ndim == 3:
        # Every path once before any twice, in a random order.
        reps = -(-S // f.shape[0])
        order = np.concatenate([rng.permutation(f.shape[0]) for _ in range(reps)])
        paths = order[:S]
        exog = f[paths, :h]
    else:
        paths = np.full(S, -1)
        exog = np.broadcast_to(f[:h], (S, h, f.shape[-1])).copy()
    lo, hi = problem.control_bounds
    mid = np.broadcast_to(0.5 * (lo + hi), (S, h, problem.spec.n_controls))
    nominal = rollout(
        problem.model, problem.spec, problem.hist, exog, mid, sample=False
    )
    assert nominal.var is not None
    var = np.asarray(nominal.var, dtype=float)
    bad = ~np.isfinite(var)
    if bad.any():
        # A diverged nominal path: the largest variance seen stands in (as for
        # the tracking term's v_t).
        good = var[~bad]
        var = np.where(bad, good.max() if good.size else 0.0, var)
    scale = np.sqrt(np.maximum(var, 0.0))
    z = rng.standard_normal((S, h))
    return Scenarios(exog=exog, scale=scale, innovations=scale * z, paths=paths)


# --------------------------------------------------------------- risk rows
def _is_numpy(a: Any) -> bool:
    return isinstance(a, np.ndarray)


def _cvar_weights(alpha: float, n: int) -> np.ndarray:
    """Weights on the sorted (worst first) scenarios: the empirical CVaR_α."""
    k = (1.0 - alpha) * n
    w = np.zeros(n)
    full = math.floor(k)
    w[:full] = 1.0 / k
    if full < n and k > full:
        w[full] = (k - full) / k
    return w


def _moments(T: Any, noise_var: float = 0.0, extra_var: Any = 0.0) -> tuple[Any, Any]:
    """Scenario mean and std (ddof 1, floored) over axis 1 of (n, S, h).

    ``noise_var`` (the sensor's) comes off the variance first, at least to 0;
    ``extra_var`` (per step, the online correction's) is added after.
    """
    S = T.shape[1]
    mu = T.mean(1)
    d = T - mu[:, None]
    var = (d * d).sum(1) / (S - 1) - noise_var
    if _is_numpy(T):
        return mu, np.sqrt(np.maximum(var, 0.0) + extra_var + 1e-12)
    import torch

    extra = torch.as_tensor(extra_var, dtype=T.dtype)
    return mu, (torch.clamp(var, min=0.0) + extra + 1e-12).sqrt()


def _band(problem: ControlProblem) -> tuple[np.ndarray, np.ndarray]:
    """The comfort band over the risk term's L steps."""
    assert problem.risk is not None
    L = problem.risk.leads(problem.horizon)
    lo, hi = problem.band_path
    return lo[:L], hi[:L]


def _ops(a: Any) -> Any:
    """The array shim of ``a``: numpy or torch."""
    if _is_numpy(a):
        return NP
    import torch

    return TorchOps(torch)


def _discomfort(problem: ControlProblem, T: Any) -> Any:
    """D_s in K·h per member and scenario over the L steps, (n, S)."""
    lo, hi = _band(problem)
    T = T[..., : len(lo)]
    xp = _ops(T)
    out = band_excess(T, xp.asarray(lo), xp.asarray(hi), xp)
    return out.sum(-1) * problem.step_hours


def risk_residuals(problem: ControlProblem, T: Any) -> Any:
    """Risk rows (n, n_risk) from scenario temperatures T (n, S, h), numpy or torch."""
    risk = problem.risk
    assert risk is not None
    lo, hi = _band(problem)
    S = T.shape[1]
    if risk.objective == "chance":
        k_lo, k_hi, nv = risk.bound_factors(S, len(lo))
        bias, extra = risk.correction(len(lo))
        mu, sd = _moments(T[..., : len(lo)], nv, extra)
        xp = _ops(T)
        mu = mu + xp.asarray(bias)
        r_lo = xp.relu(xp.asarray(lo) - (mu - xp.asarray(k_lo) * sd))
        r_hi = xp.relu(mu + xp.asarray(k_hi) * sd - xp.asarray(hi))
        return xp.cat([r_lo, r_hi], 1)
    D = _discomfort(problem, T)
    w = _cvar_weights(risk.alpha, S)
    coef = math.sqrt(2.0 * risk.cvar_weight)
    xp = _ops(D)
    if _is_numpy(D):
        c = -np.sort(-D, axis=1) @ w
    else:
        import torch

        srt = torch.sort(D, dim=1, descending=True).values
        c = srt @ torch.as_tensor(w, dtype=torch.float64)
    # Like the energy term's: the torch sqrt has a floor (sqrt'(0) is infinite).
    return (coef * xp.sqrt(xp.clip(c, 0.0)))[:, None]


def risk_vjp(problem: ControlProblem, T: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Cotangent of the scenario temperatures (n, S, h) from that of the risk rows."""
    risk = problem.risk
    assert risk is not None
    lo, hi = _band(problem)
    n, S, h = T.shape
    L = len(lo)
    out = np.zeros((n, S, h))
    TL = T[..., :L]
    if risk.objective == "chance":
        k_lo, k_hi, nv = risk.bound_factors(S, L)
        bias, extra = risk.correction(L)
        mu, sd = _moments(TL, nv, extra)
        mu = mu + bias
        # relu'(0) = 0, as torch's; clamp passes var = noise_var, as torch's.
        a_lo = -G[:, :L] * ((lo - (mu - k_lo * sd)) > 0)  # dL/dq_lo
        a_hi = G[:, L:] * ((mu + k_hi * sd - hi) > 0)  # dL/dq_hi
        d = TL - (mu - bias)[:, None]
        live = ((d * d).sum(1) / (S - 1) - nv) >= 0
        z = d * live[:, None] / ((S - 1) * sd[:, None])  # ds/dT_s
        slope = a_hi * k_hi - a_lo * k_lo
        out[..., :L] = (a_lo + a_hi)[:, None] / S + slope[:, None] * z
        return out
    D = _discomfort(problem, T)
    w = _cvar_weights(risk.alpha, S)
    order = np.argsort(-D, axis=1, kind="stable")
    wt = np.empty_like(D)
    np.put_along_axis(wt, order, np.broadcast_to(w, D.shape), axis=1)
    c = (wt * D).sum(1)
    coef = math.sqrt(2.0 * risk.cvar_weight)
    dc = G[:, 0] * coef * 0.5 / np.sqrt(np.maximum(c, 0.0) + 1e-12) * (c >= 0)
    slope = band_slope(TL, lo, hi)
    out[..., :L] = (dc[:, None] * wt)[..., None] * slope * problem.step_hours
    return out


def risk_noise(problem: ControlProblem) -> np.ndarray:
    """Noise std of the risk rows: the softness of the chance hinges, 1 for CVaR."""
    risk = problem.risk
    assert risk is not None
    if risk.objective == "chance":
        return np.full(2 * risk.leads(problem.horizon), risk.softness)
    return np.ones(1)
