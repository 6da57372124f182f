"""A Gaussian-process model of a person's cost over a family's unit cube, with the simulation
as its prior mean, and the noisy expected improvement that picks the next trial.

The model: cost(u) = a + ρ·s(u) + g(u) + ε, with g ~ GP(0, σ²·Matérn-5/2 with one length
scale per parameter), ε ~ N(0, σ_n²), s(u) the simulation's prediction at u. All of
(σ, ℓ₁…ℓ_d, σ_n, a, ρ) are fitted to the trials by maximum likelihood (L-BFGS-B from three
starts, exact gradients through tinygp's Cholesky), every time a proposal is asked for.
ρ ≥ 0: a simulation that ranks profiles against the person's measurements gets ρ → 0 and the
model falls back to the GP alone, rather than following it. Fixing ρ = 0 (`use_prior=False`)
gives the plain BO model with a constant mean a.

Observations are padded to `N_MAX` rows (padding: huge noise, zero residual, so it adds a
constant to the likelihood and nothing to the posterior): one compiled program serves every
session length, which is what keeps a proposal under a second.

Noisy EI (Letham et al. 2019, "Constrained Bayesian optimization with noisy experiments"):
draw S joint samples of the noise-free cost at the observed points from the posterior; for
each, condition the GP on them as exact values and take the analytic EI below that sample's
best; average over samples. Unlike EI against the best *measured* cost, a lucky noisy trial
does not become a bar nothing can clear.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
import tinygp

N_MAX = 64
PAD_NOISE = 1e8
JITTER = 1e-8
N_EI_SAMPLES = 64
MAX_ITER = 40
# Bounds of the hyperparameters, costs in fractions (0.05 = 5 percentage points), the
# parameters on the unit cube.
BOUNDS = {
    "log_amp": (np.log(0.005), np.log(2.0)),
    "log_ell": (np.log(0.03), np.log(3.0)),
    "log_noise": (np.log(0.002), np.log(0.3)),
    "a": (-2.0, 2.0),
    "rho": (0.0, 3.0),
}


@dataclasses.dataclass(frozen=True)
class GPFit:
    """Fitted hyperparameters (natural units) and the data they were fitted to."""

    amp: float
    length_scales: tuple[float, ...]
    noise: float
    a: float
    rho: float
    neg_log_likelihood: float


def _kernel(log_amp, log_ell):
    # tinygp's Matérn kernels default to the L1 distance, which is not positive definite in
    # more than one dimension: the Euclidean one is the Matérn-5/2 of the literature.
    matern = tinygp.kernels.Matern52(distance=tinygp.kernels.distance.L2Distance())
    return jnp.exp(2 * log_amp) * tinygp.transforms.Linear(jnp.exp(-log_ell), matern)


def _unpack(theta, d):
    return theta[0], theta[1 : 1 + d], theta[1 + d], theta[2 + d], theta[3 + d]


def _neg_log_likelihood(theta, X, y, s, mask):
    d = X.shape[1]
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    gp = tinygp.GaussianProcess(_kernel(log_amp, log_ell), X, diag=diag)
    # The padding's constant share is removed, so the value is the real data's.
    pad_const = 0.5 * jnp.sum(~mask) * jnp.log(2 * jnp.pi * PAD_NOISE)
    return -gp.log_probability(resid) - pad_const


_nll_and_grad = jax.jit(jax.value_and_grad(_neg_log_likelihood))


def _pad(X, y, s):
    n, d = X.shape
    if n > N_MAX:
        raise ValueError(f"the GP holds at most {N_MAX} trials, got {n}")
    Xp = np.full((N_MAX, d), 0.5)
    Xp[:n] = X
    yp, sp = np.zeros(N_MAX), np.zeros(N_MAX)
    yp[:n], sp[:n] = y, s
    mask = np.arange(N_MAX) < n
    return jnp.asarray(Xp), jnp.asarray(yp), jnp.asarray(sp), jnp.asarray(mask)


def fit_gp(X, y, s=None, use_prior=True, seed=0, warm: GPFit | None = None) -> GPFit:
    """Maximum-likelihood hyperparameters for trials `X` (n, d) on the unit cube, costs `y`
    (n,) and the simulation's predictions `s` (n,) there.

    **Arguments:**

    - `X`, `y`, `s`: the trials; `s` may be None when `use_prior` is False.
    - `use_prior`: False fixes ρ = 0 (the prior mean is the constant a).
    - `seed`: the random start's draw (used when there is no `warm` fit).
    - `warm`: the previous proposal's fit, a start close to the new optimum.

    **Returns:** a [`GPFit`][].
    """
    X, y = np.asarray(X, float), np.asarray(y, float)
    n, d = X.shape
    s = np.zeros(n) if s is None or not use_prior else np.asarray(s, float)
    Xp, yp, sp, mask = _pad(X, y, s)
    bounds = (
        [BOUNDS["log_amp"]]
        + [BOUNDS["log_ell"]] * d
        + [BOUNDS["log_noise"], BOUNDS["a"], BOUNDS["rho"] if use_prior else (0.0, 0.0)]
    )
    spread = float(np.std(y)) if n > 1 else 0.05

    def start_at(ell):
        return np.array(
            [np.log(max(spread, 0.01))]
            + [np.log(ell)] * d
            + [np.log(0.05), float(np.mean(y)), 1.0 if use_prior else 0.0]
        )

    rng = np.random.default_rng(seed)
    if warm is not None and len(warm.length_scales) == d:
        third = np.asarray(_theta(warm))
    else:
        third = np.array([rng.uniform(lo, hi) for lo, hi in bounds])
    best = None
    # Short and long length scales and the last fit (else a random draw): the likelihood of a
    # few trials has local optima (a wiggly fit that interpolates, a smooth one that explains
    # them). Each start's iterations are capped so that a proposal stays under a second.
    for start in (start_at(0.2), start_at(1.0), third):
        start = np.clip(start, [b[0] for b in bounds], [b[1] for b in bounds])

        def fun(theta):
            v, g = _nll_and_grad(jnp.asarray(theta), Xp, yp, sp, mask)
            v, g = float(v), np.asarray(g, dtype=float)
            if not np.isfinite(v):
                return 1e10, np.zeros_like(g)
            return v, g

        res = scipy.optimize.minimize(
            fun, start, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": MAX_ITER}
        )
        if best is None or res.fun < best.fun:
            best = res
    theta = best.x
    return GPFit(
        amp=float(np.exp(theta[0])),
        length_scales=tuple(float(v) for v in np.exp(theta[1 : 1 + d])),
        noise=float(np.exp(theta[1 + d])),
        a=float(theta[2 + d]),
        rho=float(theta[3 + d]),
        neg_log_likelihood=float(best.fun),
    )


def _theta(fit: GPFit):
    return jnp.asarray(
        [np.log(fit.amp), *np.log(fit.length_scales), np.log(fit.noise), fit.a, fit.rho]
    )


@jax.jit
def _posterior(theta, X, y, s, mask, Xc, sc):
    d = X.shape[1]
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    gp = tinygp.GaussianProcess(_kernel(log_amp, log_ell), X, diag=diag)
    cond = gp.condition(resid, Xc).gp
    return a + rho * sc + cond.loc, cond.variance


def posterior(fit: GPFit, X, y, s, Xc, sc):
    """Posterior mean and standard deviation of the noise-free cost at `Xc` (m, d), whose
    simulation predictions are `sc` (m,) (ignored when ρ = 0).

    **Returns:** `(mean, sd)`, two (m,) numpy arrays.
    """
    X, y = np.asarray(X, float), np.asarray(y, float)
    s = np.zeros(len(y)) if s is None else np.asarray(s, float)
    sc = np.zeros(len(Xc)) if sc is None else np.asarray(sc, float)
    Xp, yp, sp, mask = _pad(X, y, s)
    mean, var = _posterior(_theta(fit), Xp, yp, sp, mask, jnp.asarray(Xc), jnp.asarray(sc))
    return np.asarray(mean), np.sqrt(np.maximum(np.asarray(var), 0.0))


def _ei(mu, sd, best):
    z = (best - mu) / sd
    return sd * (z * jax.scipy.stats.norm.cdf(z) + jax.scipy.stats.norm.pdf(z))


@jax.jit
def _noisy_ei(theta, X, y, s, mask, Xc, sc, normals):
    d = X.shape[1]
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    kernel = _kernel(log_amp, log_ell)
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    post = tinygp.GaussianProcess(kernel, X, diag=diag).condition(resid, X).gp
    cov = post.covariance + JITTER * jnp.eye(X.shape[0])
    # Samples of the noise-free residual at the trials (padding rows: held at the prior 0).
    chol = jnp.linalg.cholesky(cov)
    f = post.loc[None, :] + normals @ chol.T
    f = jnp.where(mask[None, :], f, 0.0)
    # Exact conditioning on those values; padding rows take an enormous variance instead.
    K = kernel(X, X) + jnp.diag(jnp.where(mask, JITTER * jnp.exp(2 * log_amp), PAD_NOISE))
    Kc = kernel(Xc, X)
    L = jnp.linalg.cholesky(K)
    A = jax.scipy.linalg.cho_solve((L, True), Kc.T).T  # (m, N_MAX)
    var_c = jnp.exp(2 * log_amp) - jnp.sum(A * Kc, axis=1)
    sd_c = jnp.sqrt(jnp.maximum(var_c, 1e-12))
    prior_c = a + rho * sc
    mu_c = prior_c[None, :] + f @ A.T  # (S, m)
    costs = jnp.where(mask[None, :], f + (a + rho * s)[None, :], jnp.inf)
    best = jnp.min(costs, axis=1)
    return jnp.mean(_ei(mu_c, sd_c[None, :], best[:, None]), axis=0)


def noisy_expected_improvement(fit: GPFit, X, y, s, Xc, sc, seed=0):
    """Noisy EI (module docstring) of each candidate in `Xc` (m, d), for minimisation.

    **Returns:** (m,) numpy array, ≥ 0.
    """
    X, y = np.asarray(X, float), np.asarray(y, float)
    s = np.zeros(len(y)) if s is None else np.asarray(s, float)
    sc = np.zeros(len(Xc)) if sc is None else np.asarray(sc, float)
    Xp, yp, sp, mask = _pad(X, y, s)
    normals = np.random.default_rng(seed).standard_normal((N_EI_SAMPLES, N_MAX))
    ei = _noisy_ei(
        _theta(fit), Xp, yp, sp, mask, jnp.asarray(Xc), jnp.asarray(sc), jnp.asarray(normals)
    )
    return np.asarray(ei)
