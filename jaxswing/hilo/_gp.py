"""A Gaussian-process model of a person's cost over a family's unit cube, with the simulation
as its prior mean, and the noisy expected improvement that picks the next trial.

The model: cost(u) = a + ρ·s(u) + g(u) + ε, with g ~ GP(0, σ²·Matérn-5/2 with one length
scale per parameter), ε ~ N(0, σ_n²), s(u) the simulation's prediction at u. All of
(σ, ℓ₁…ℓ_d, σ_n, a, ρ) are fitted to the trials by maximum likelihood (L-BFGS from three
starts, `MAX_ITER` iterations each, the gradient in closed form, the bounds by a sigmoid
change of variables), every time a proposal is asked for.
ρ is a regression coefficient with either sign, as in Kennedy and O'Hagan's (2000) model of a
cheap code beneath an expensive one: a simulation unrelated to the person's measurements gets
ρ → 0 and the model falls back to the GP alone, and one that ranks profiles the wrong way
round gets ρ < 0, which is what the measurements say about it, rather than being followed.
Fixing ρ = 0 (`use_prior=False`) gives the plain BO model with a constant mean a.

Observations are padded to one of `PAD_ROWS` rows (padding: huge noise, zero residual, so it
adds a constant to the likelihood and nothing to the posterior): a few compiled programs
serve every session length, which is what keeps a proposal under a second. Every function
has a many-runs twin (`fit_gps`, `posteriors`, `noisy_expected_improvements`): one program
over runs that hold the same number of trials (the fits `vmap`ped, the posterior and the EI
run by run: `_run_by_run` says why), which is how the benchmark runs its thousands of
searches; the one-run functions are that program on a batch of one.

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
import tinygp

# Trials are padded to the smallest of these row counts that holds them.
PAD_ROWS = (8, 16, 32, 64)
PAD_NOISE = 1e8
JITTER = 1e-8
N_EI_SAMPLES = 64
MAX_ITER = 40
LBFGS_MEMORY = 6
LINE_STEPS = (1.0, 0.5, 0.2, 0.05)
CHUNK_RUNS = 32
# Bounds of the hyperparameters, costs in fractions (0.05 = 5 percentage points), the
# parameters on the unit cube.
BOUNDS = {
    "log_amp": (np.log(0.005), np.log(2.0)),
    "log_ell": (np.log(0.03), np.log(3.0)),
    "log_noise": (np.log(0.002), np.log(0.3)),
    "a": (-2.0, 2.0),
    "rho": (-3.0, 3.0),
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
    # The likelihood as tinygp computes it: the reference the closed-form fit
    # (`_nll_value_and_grad`) is checked against in tests/test_hilo.py.
    d = X.shape[1]
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    gp = tinygp.GaussianProcess(_kernel(log_amp, log_ell), X, diag=diag)
    # The padding's constant share is removed, so the value is the real data's.
    pad_const = 0.5 * jnp.sum(~mask) * jnp.log(2 * jnp.pi * PAD_NOISE)
    return -gp.log_probability(resid) - pad_const


_SQRT5 = float(np.sqrt(5.0))


def _matern52(log_amp, log_ell, X):
    """`_kernel`'s matrix on `X`, written out with the pieces its gradient reuses: the
    scaled points Z, the distances r, e^{−√5 r}, and K."""
    Z = X * jnp.exp(-log_ell)
    sq = jnp.sum(Z * Z, axis=1)
    r2 = jnp.maximum(sq[:, None] + sq[None, :] - 2 * Z @ Z.T, 0.0)
    r = jnp.sqrt(r2 + 1e-300)  # r = 0 on the diagonal, where √ has no derivative
    decay = jnp.exp(-_SQRT5 * r)
    return Z, r, decay, jnp.exp(2 * log_amp) * (1 + _SQRT5 * r + 5.0 / 3.0 * r * r) * decay


def _gaussian_nll(quadratic, L, mask):
    """−log N(r; 0, K) from rᵀK⁻¹r and K's Cholesky factor, less the padding rows' constant
    share (as `_neg_log_likelihood` removes it)."""
    return (
        0.5 * quadratic
        + jnp.sum(jnp.log(jnp.diag(L)))
        + 0.5 * jnp.sum(mask) * jnp.log(2 * jnp.pi)
        - 0.5 * jnp.sum(~mask) * jnp.log(PAD_NOISE)
    )


def _nll_value_and_grad(theta, X, y, s, mask):
    """`_neg_log_likelihood` and its gradient, the gradient in closed form:
    ∂/∂θ = Σᵢⱼ Wᵢⱼ ∂Kᵢⱼ/∂θ with W = ½(K⁻¹ − ααᵀ), α = K⁻¹r (and −Σα, −Σαs for a, ρ).

    Reverse mode through a batch of Cholesky factorisations cost 8× the value; this costs
    about 3× (tests/test_hilo.py checks it against `jax.grad` of the tinygp likelihood).
    """
    n, d = X.shape
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    Z, r, decay, K_f = _matern52(log_amp, log_ell, X)
    amp2 = jnp.exp(2 * log_amp)
    noise2 = jnp.exp(2 * log_noise)
    L = jnp.linalg.cholesky(K_f + jnp.diag(jnp.where(mask, noise2, PAD_NOISE)))
    L_inv = jax.scipy.linalg.solve_triangular(L, jnp.eye(n), lower=True)
    K_inv = L_inv.T @ L_inv
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    alpha = K_inv @ resid
    value = _gaussian_nll(resid @ alpha, L, mask)
    W = 0.5 * (K_inv - jnp.outer(alpha, alpha))
    # ∂K/∂log ℓₖ = σ²·(5/3)(1 + √5 r)e^{−√5 r}·(zᵢₖ − zⱼₖ)²; the sum over i, j of C·(zᵢₖ − zⱼₖ)²
    # is 2(Σᵢ zᵢₖ² Σⱼ Cᵢⱼ − (ZᵀCZ)ₖₖ) for a symmetric C.
    C = W * amp2 * (5.0 / 3.0) * (1 + _SQRT5 * r) * decay
    g_ell = 2 * (
        jnp.sum(Z * Z * jnp.sum(C, axis=1)[:, None], axis=0) - jnp.sum(Z * (C @ Z), axis=0)
    )
    grad = jnp.concatenate(
        [
            jnp.sum(W * 2 * K_f)[None],
            g_ell,
            jnp.sum(jnp.diag(W) * jnp.where(mask, 2 * noise2, 0.0))[None],
            -jnp.sum(alpha)[None],
            -jnp.sum(alpha * s)[None],
        ]
    )
    return value, grad


def _nll_value(theta, X, y, s, mask):
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, X.shape[1])
    K_f = _matern52(log_amp, log_ell, X)[3]
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    L = jnp.linalg.cholesky(K_f + jnp.diag(diag))
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    z = jax.scipy.linalg.solve_triangular(L, resid, lower=True)
    return _gaussian_nll(z @ z, L, mask)


def _lbfgs(value_and_grad, value, z0):
    """Minimise from `z0` by L-BFGS (memory `LBFGS_MEMORY`) for `MAX_ITER` iterations, each
    line search trying the steps `LINE_STEPS` side by side and keeping the lowest value.

    A fixed amount of work per iteration is what lets many fits run as one `vmap`: a
    sequential line search (scipy's, optax's zoom) makes every fit in a batch wait for the
    longest one.
    """
    p = z0.shape[0]
    steps = jnp.asarray(LINE_STEPS)

    def direction(g, S, Y):
        # Two-loop recursion; row 0 is the newest pair, an empty row (zeros) drops out.
        sy = jnp.sum(S * Y, axis=1)
        inv = jnp.where(sy > 0, 1.0 / jnp.where(sy > 0, sy, 1.0), 0.0)
        q, alphas = g, []
        for i in range(LBFGS_MEMORY):
            alpha = inv[i] * S[i] @ q
            q = q - alpha * Y[i]
            alphas.append(alpha)
        yy = Y[0] @ Y[0]
        gamma = jnp.where(sy[0] > 0, sy[0] / jnp.where(yy > 0, yy, 1.0), 0.0)
        # No pair yet: a first step of unit length in z.
        gamma = jnp.where(gamma > 0, gamma, 1.0 / jnp.maximum(jnp.linalg.norm(g), 1e-12))
        r = gamma * q
        for i in reversed(range(LBFGS_MEMORY)):
            r = r + S[i] * (alphas[i] - inv[i] * Y[i] @ r)
        return -r

    def step(carry, _):
        z, f, g, S, Y = carry
        dz = direction(g, S, Y)
        dz = jnp.where(g @ dz < 0, dz, -g / jnp.maximum(jnp.linalg.norm(g), 1e-12))
        trial = jax.vmap(lambda t: value(z + t * dz))(steps)
        trial = jnp.where(jnp.isfinite(trial), trial, jnp.inf)
        best = jnp.argmin(trial)
        moved = trial[best] < f
        z_new = jnp.where(moved, z + steps[best] * dz, z)
        f_new, g_new = value_and_grad(z_new)
        s_k, y_k = z_new - z, g_new - g
        keep = moved & (s_k @ y_k > 1e-12)
        S = jnp.where(keep, jnp.concatenate([s_k[None], S[:-1]]), S)
        Y = jnp.where(keep, jnp.concatenate([y_k[None], Y[:-1]]), Y)
        return (z_new, jnp.where(moved, f_new, f), jnp.where(moved, g_new, g), S, Y), None

    f0, g0 = value_and_grad(z0)
    memory = jnp.zeros((LBFGS_MEMORY, p))
    (z, f, _, _, _), _ = jax.lax.scan(step, (z0, f0, g0, memory, memory), None, length=MAX_ITER)
    return z, f


def _fit_padded(starts, X, y, s, mask, lo, hi):
    """The best of L-BFGS runs from each row of `starts` (in z: θ = lo + (hi − lo)·σ(z),
    which keeps every θ inside its bounds; lo = hi pins one, as ρ = 0 does)."""

    def theta_of(z):
        return lo + (hi - lo) * jax.nn.sigmoid(z)

    def value_and_grad(z):
        v, g = _nll_value_and_grad(theta_of(z), X, y, s, mask)
        sig = jax.nn.sigmoid(z)
        v = jnp.where(jnp.isfinite(v), v, jnp.inf)
        return v, jnp.where(jnp.isfinite(g), g * (hi - lo) * sig * (1 - sig), 0.0)

    def value(z):
        return _nll_value(theta_of(z), X, y, s, mask)

    z, f = jax.vmap(lambda z0: _lbfgs(value_and_grad, value, z0))(starts)
    best = jnp.argmin(f)
    return theta_of(z[best]), f[best]


_fit_batch = jax.jit(jax.vmap(_fit_padded, in_axes=(0, 0, 0, 0, 0, None, None)))


def _rows(n: int) -> int:
    """Rows the trials are padded to: the smallest of `PAD_ROWS` that holds `n` (one compiled
    program per size, and a short session does not pay for the longest's matrices)."""
    for rows in PAD_ROWS:
        if n <= rows:
            return rows
    raise ValueError(f"the GP holds at most {PAD_ROWS[-1]} trials, got {n}")


def _pad_runs(X, y, s):
    """Runs' trials (runs, n, …) padded to `_rows(n)` rows (padding: the cube's centre, zero
    cost, and a mask that gives it `PAD_NOISE`)."""
    runs, n, d = X.shape
    rows = _rows(n)
    Xp = np.full((runs, rows, d), 0.5)
    Xp[:, :n] = X
    yp, sp = np.zeros((runs, rows)), np.zeros((runs, rows))
    yp[:, :n], sp[:, :n] = y, s
    mask = np.broadcast_to(np.arange(rows) < n, (runs, rows))
    return Xp, yp, sp, mask


def _bounds(d: int, use_prior: bool) -> tuple[np.ndarray, np.ndarray]:
    rows = (
        [BOUNDS["log_amp"]]
        + [BOUNDS["log_ell"]] * d
        + [BOUNDS["log_noise"], BOUNDS["a"], BOUNDS["rho"] if use_prior else (0.0, 0.0)]
    )
    return np.array([b[0] for b in rows]), np.array([b[1] for b in rows])


def _starts(y, d, use_prior, seed, warm):
    """Short and long length scales and the last fit (else a random draw), in z: the
    likelihood of a few trials has local optima (a wiggly fit that interpolates, a smooth one
    that explains them)."""
    lo, hi = _bounds(d, use_prior)
    n = len(y)
    spread = float(np.std(y)) if n > 1 else 0.05

    def start_at(ell):
        return np.array(
            [np.log(max(spread, 0.01))]
            + [np.log(ell)] * d
            + [np.log(0.05), float(np.mean(y)), 1.0 if use_prior else 0.0]
        )

    if warm is not None and len(warm.length_scales) == d:
        third = np.asarray(_theta(warm))
    else:
        rng = np.random.default_rng(seed)
        third = np.array([rng.uniform(a, b) for a, b in zip(lo, hi)])
    theta = np.stack([start_at(0.2), start_at(1.0), third])
    width = np.where(hi > lo, hi - lo, 1.0)
    frac = np.clip((theta - lo) / width, 1e-3, 1 - 1e-3)
    return np.log(frac / (1 - frac))


def fit_gps(X, y, s=None, use_prior=True, seeds=0, warm=None) -> list[GPFit]:
    """Maximum-likelihood hyperparameters of many runs at once, in one `vmap`ped program:
    each run is fitted exactly as [`fit_gp`][] fits it alone.

    **Arguments:** `X` (runs, n, d), `y` (runs, n), `s` (runs, n) or None, `seeds` an int or
    one per run, `warm` None or one [`GPFit`][] (or None) per run; every run holds the same
    number n of trials.

    **Returns:** one [`GPFit`][] per run.
    """
    X, y = np.asarray(X, float), np.asarray(y, float)
    runs, n, d = X.shape
    s = np.zeros((runs, n)) if s is None or not use_prior else np.asarray(s, float)
    seeds = np.broadcast_to(np.asarray(seeds), (runs,))
    warm = [None] * runs if warm is None else warm
    Xp, yp, sp, mask = _pad_runs(X, y, s)
    starts = np.stack([_starts(y[i], d, use_prior, int(seeds[i]), warm[i]) for i in range(runs)])
    lo, hi = _bounds(d, use_prior)
    theta, nll = _in_chunks(lambda *a: _fit_batch(*a, lo, hi), starts, Xp, yp, sp, mask)
    return [_fit_of(theta[i], nll[i], d) for i in range(runs)]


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
    s = None if s is None else np.asarray(s, float)[None]
    return fit_gps(
        np.asarray(X, float)[None], np.asarray(y, float)[None], s, use_prior, seed, [warm]
    )[0]


def _fit_of(theta, nll, d) -> GPFit:
    return GPFit(
        amp=float(np.exp(theta[0])),
        length_scales=tuple(float(v) for v in np.exp(theta[1 : 1 + d])),
        noise=float(np.exp(theta[1 + d])),
        a=float(theta[2 + d]),
        rho=float(theta[3 + d]),
        neg_log_likelihood=float(nll),
    )


def _theta(fit: GPFit):
    return jnp.asarray(
        [np.log(fit.amp), *np.log(fit.length_scales), np.log(fit.noise), fit.a, fit.rho]
    )


def _posterior(theta, X, y, s, mask, Xc, sc):
    d = X.shape[1]
    log_amp, log_ell, log_noise, a, rho = _unpack(theta, d)
    resid = jnp.where(mask, y - a - rho * s, 0.0)
    diag = jnp.where(mask, jnp.exp(2 * log_noise), PAD_NOISE)
    gp = tinygp.GaussianProcess(_kernel(log_amp, log_ell), X, diag=diag)
    cond = gp.condition(resid, Xc).gp
    return a + rho * sc + cond.loc, cond.variance


def _run_by_run(fn):
    """`fn` over the leading (run) axis of its arguments, one run after another (`lax.map`).

    Not `vmap`: a batched LAPACK call (Cholesky, triangular solve) on the CPU splits its batch
    over XLA's intra-op thread pool and blocks its thread until the pieces are done. Two such
    calls that do not depend on each other run at once, and when they hold every thread of
    the pool, neither piece can run: on a 2-core machine the noisy EI's program (tinygp's
    conditioning beside the exact one) hung from about 56 runs in a call (docs/hilo.md). One
    run at a time, every call is unbatched and runs on its own thread; on one core that took
    as long as the `vmap`ped program."""
    return jax.jit(lambda *args: jax.lax.map(lambda row: fn(*row), args))


# Candidates (and their simulation predictions) one per run.
_posterior_batch = _run_by_run(_posterior)


def _in_chunks(program, *arrays):
    """`program` over the runs (leading axis) of `arrays`, `CHUNK_RUNS` at a time, the last
    chunk padded with copies of its first run: one compiled shape for any number of runs."""
    runs = arrays[0].shape[0]
    size = min(runs, CHUNK_RUNS)
    parts = []
    for start in range(0, runs, size):
        chunk = [np.asarray(a[start : start + size]) for a in arrays]
        short = size - chunk[0].shape[0]
        if short:
            chunk = [np.concatenate([c, np.repeat(c[:1], short, axis=0)]) for c in chunk]
        keep = size - short
        parts.append(jax.tree.map(lambda x, keep=keep: x[:keep], jax.device_get(program(*chunk))))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)


def _inputs(fits, X, y, s, Xc, sc):
    X, y = np.asarray(X, float), np.asarray(y, float)
    runs, n, _ = X.shape
    s = np.zeros((runs, n)) if s is None else np.asarray(s, float)
    Xc = np.broadcast_to(np.asarray(Xc, float), (runs, *np.shape(Xc)[-2:]))
    sc = (
        np.zeros(Xc.shape[:2])
        if sc is None
        else np.broadcast_to(np.asarray(sc, float), Xc.shape[:2])
    )
    theta = np.stack([_theta(f) for f in fits])
    return (theta, *_pad_runs(X, y, s), Xc, sc)


def posteriors(fits, X, y, s, Xc, sc):
    """[`posterior`][] of many runs at once: `fits` one per run, `X` (runs, n, d), `y` and
    `s` (runs, n) (`s` None when no run uses the prior), `Xc` (m, d) or (runs, m, d), `sc`
    alike or None.

    **Returns:** `(mean, sd)`, two (runs, m) numpy arrays.
    """
    mean, var = _in_chunks(_posterior_batch, *_inputs(fits, X, y, s, Xc, sc))
    return mean, np.sqrt(np.maximum(var, 0.0))


def posterior(fit: GPFit, X, y, s, Xc, sc):
    """Posterior mean and standard deviation of the noise-free cost at `Xc` (m, d), whose
    simulation predictions are `sc` (m,) (ignored when ρ = 0).

    **Returns:** `(mean, sd)`, two (m,) numpy arrays.
    """
    mean, sd = posteriors([fit], *_one_run(X, y, s), Xc, sc)
    return mean[0], sd[0]


def _one_run(X, y, s):
    return (
        np.asarray(X, float)[None],
        np.asarray(y, float)[None],
        None if s is None else np.asarray(s, float)[None],
    )


def _ei(mu, sd, best):
    z = (best - mu) / sd
    return sd * (z * jax.scipy.stats.norm.cdf(z) + jax.scipy.stats.norm.pdf(z))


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
    A = jax.scipy.linalg.cho_solve((L, True), Kc.T).T  # (m, rows)
    var_c = jnp.exp(2 * log_amp) - jnp.sum(A * Kc, axis=1)
    sd_c = jnp.sqrt(jnp.maximum(var_c, 1e-12))
    prior_c = a + rho * sc
    mu_c = prior_c[None, :] + f @ A.T  # (S, m)
    costs = jnp.where(mask[None, :], f + (a + rho * s)[None, :], jnp.inf)
    best = jnp.min(costs, axis=1)
    return jnp.mean(_ei(mu_c, sd_c[None, :], best[:, None]), axis=0)


_noisy_ei_batch = _run_by_run(_noisy_ei)


def noisy_expected_improvements(fits, X, y, s, Xc, sc, seeds):
    """[`noisy_expected_improvement`][] of many runs at once (shapes as [`posteriors`][];
    `seeds` one per run).

    **Returns:** (runs, m) numpy array, ≥ 0.
    """
    theta, Xp, yp, sp, mask, Xc, sc = _inputs(fits, X, y, s, Xc, sc)
    rows = mask.shape[1]
    normals = np.stack(
        [np.random.default_rng(seed).standard_normal((N_EI_SAMPLES, rows)) for seed in seeds]
    )
    return _in_chunks(_noisy_ei_batch, theta, Xp, yp, sp, mask, Xc, sc, normals)


def noisy_expected_improvement(fit: GPFit, X, y, s, Xc, sc, seed=0):
    """Noisy EI (module docstring) of each candidate in `Xc` (m, d), for minimisation.

    **Returns:** (m,) numpy array, ≥ 0.
    """
    return noisy_expected_improvements([fit], *_one_run(X, y, s), Xc, sc, [seed])[0]
