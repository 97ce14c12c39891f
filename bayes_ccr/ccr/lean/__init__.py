"""The lean predictive form of a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR`.

A fitted estimator answers through objects: input validation, the gate and
expert classes, gpytorch / pyro modules, one Python call per expert. A rollout
calls the model once per step of a 96-step horizon for all members at once, so
that machinery is paid 96 times per forward. :class:`LeanCCR` is the same
mixture written over plain arrays, built once from the fitted estimator
(``BayesianCCR.lean()``):

    p(y | x) = Σ_l w_l(x) N(y; μ_l(x), c_l·σ_l²(x)),   x_s = (x − min) / scale,

w the gate probabilities tempered by the estimator's ``gate_temperature_`` τ
(w ∝ g^{1/τ}; for the softmax gate softmax(z/τ), z the logits), or one-hot on
their argmax (``gating="hard"``), μ_l, σ_l² the experts' predictive moments
(noise included) and c_l the estimator's ``variance_scales_``: the calibrated
mixture ``predict_dist`` returns, whatever the calibration.  It has

* a numpy twin: :meth:`LeanCCR.moments`, :meth:`LeanCCR.mean` (no variance
  solve: what a planning rollout needs), :meth:`LeanCCR.components`
  (weights, means, variances for sampling) and :meth:`LeanCCR.mean_and_grad`
  (the mixture mean and its gradient in the raw inputs, derived by hand);
* a torch twin: :meth:`LeanCCR.moments_torch`, :meth:`LeanCCR.mean_torch`,
  differentiable in X, with no gpytorch or pyro module calls.

Both twins evaluate one set of formulas written against a small shim of array
operations (:mod:`bayes_ccr.ccr.lean.ops`), so they cannot drift apart.  Every method
is batched over any leading dimensions: X ``(..., n_features)`` gives
``(...)`` (or ``(..., n_components)``).

Experts, as arrays (the formulas of each expert module, whose numpy caches
``_np`` are reused):

* GP experts (exact ``gp``, sparse ``sparse_gp``, and an exact GP that
  delegated to the sparse one) of one kernel and kind are stacked into one
  block: their training / inducing points are padded to a common size, so one
  batched product serves all of them.  Padding points sit 10⁶ lengthscales
  away (their kernel values are exactly 0) with weight 0.  Mean:
  ``c + k(x, Z) α`` (sparse: α = L⁻ᵀ m of the whitened strategy).  Variance:
  exact ``k(x, x) − |L⁻¹ k(x, Z)|² + σ²`` by the cached Cholesky factor L
  (padded with the identity); sparse ``k(x, x) + jitter + rowsum((T S) ∘ T) −
  rowsum(T ∘ T) + σ²``, T = k(x, Z) L⁻ᵀ.  Kernels: Matérn 5/2 and RBF, ARD.
* ``poly``: the polynomial design, coefficients and their covariance; the
  Student-t predictive's moments.
* ``bnn``: the stored posterior draws (first layers stacked); the moments of
  the equal-weight mixture over draws (one component of the CCR mixture, as in
  ``predict_dist``).

Gates: the softmax network (tanh hidden layer or linear) in both twins; the
random forest by its node arrays (:func:`~bayes_ccr.ccr.gates.trees.forest_predict`)
and XGBoost by its own booster (rebuilt from the booster's JSON bytes), both in
numpy only: tree gates and hard gating are piecewise constant in x, so the
torch twin takes their probabilities as constants and :meth:`mean_and_grad`
gives them zero gradient, as the estimator's torch path does.

What it does not do: validate beyond the last dimension of X (NaN in gives NaN
out, or an arbitrary tree branch), or fit a calibration (it evaluates the one
the estimator fitted; ``calibration`` records the method).

``dtype="float32"`` stores every array in float32 and computes in it (both
twins); default float64 agrees with ``predict_dist`` to rounding.

Modules: ``ops`` (the array shims), ``experts`` (expert blocks), ``gates``
(the lean gate), ``reduce`` (:func:`reduce_gp`), ``predictor``
(:class:`LeanCCR`, :func:`lean_ccr`).
"""

from bayes_ccr.ccr.lean.predictor import DTYPES, LeanCCR, lean_ccr
from bayes_ccr.ccr.lean.reduce import reduce_gp

__all__ = ["DTYPES", "LeanCCR", "lean_ccr", "reduce_gp"]
