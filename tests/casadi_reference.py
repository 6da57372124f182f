"""Independent CasADi + IPOPT reference for the pendulum minimum-RMS swing (docs/models.md).

Multiple shooting on the same grid as jaxswing: zero-order-hold torques on `n_knots` equal
intervals, classic RK4 with `substeps` equal steps per interval. The NLP is built once per
(positive_work, linearised, substeps, n_knots, formulation, tolerances) and cached; swing time
and leg parameters are NLP parameters, so re-solving for a new frequency or leg only re-runs
IPOPT.

Positive work has two formulations with the same optimum: `"split"`, jaxswing's own rows
(u_k ≥ 0 as bounds, ω ≥ 0 at the end of every RK4 step but the last, where ω(T) = 0 is
imposed: together τ·ω ≥ 0 on the whole grid), and `"bilinear"`, u_k·ω_j ≥ 0 at the same
points (a harder, nonconvex set of rows for IPOPT). Tolerances: `"strict"` (tol 1e-12), or
`"jaxswing"`, the solver's own stopping test (`nlp.SolverOptions`: scaled dual 1e-7,
violation 1e-10, complementarity 1e-9), IPOPT's scaled and unscaled tests both set to it.
"""

from __future__ import annotations

import functools
import math
import time

import casadi as ca
import numpy as np

_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-12,
    "constr_viol_tol": 1e-10,
    "max_iter": 500,
    "bound_relax_factor": 0.0,  # keep u·ω ≥ 0 exactly feasible (also fewer iterations)
}

# jaxswing's defaults (`SolverOptions`): IPOPT's `tol` is its scaled overall error, with the
# same dual scaling s_d as jaxswing's; the unscaled tests are set to the same values.
_IPOPT_AS_JAXSWING = _IPOPT | {
    "tol": 1e-7,
    "dual_inf_tol": 1e-7,
    "constr_viol_tol": 1e-10,
    "compl_inf_tol": 1e-9,
}
TOLERANCES = {"strict": _IPOPT, "jaxswing": _IPOPT_AS_JAXSWING}


def _dynamics(linearised: bool) -> ca.Function:
    """f(x, u, p) with x = (θ, ω), p = (T, g, L, m)."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 4)
    g, length, mass = p[1], p[2], p[3]
    s = x[0] if linearised else ca.sin(x[0])
    xdot = ca.vertcat(x[1], -(g / length) * s + u / (mass * length**2))
    return ca.Function("f", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


def _interval(linearised: bool, n_knots: int, substeps: int) -> ca.Function:
    """One ZOH interval: (x0, u, p) -> states at the end of each of its RK4 substeps (2 × S)."""
    f = _dynamics(linearised)
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 4)
    h = p[0] / (n_knots * substeps)
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    step = ca.Function("rk4", [x, u, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    fold = step.mapaccum("substeps", substeps)  # accumulates x, maps (u, p) column-wise
    x0, u0, p0 = ca.MX.sym("x0", 2), ca.MX.sym("u"), ca.MX.sym("p", 4)
    xs = fold(x0, ca.repmat(u0, 1, substeps), ca.repmat(p0, 1, substeps))
    return ca.Function("interval", [x0, u0, p0], [xs], ["x0", "u", "p"], ["xs"]).expand()


class MinRmsSolver:
    """Cached multiple-shooting NLP; call `solve` (or time `nlpsol` directly) per problem."""

    def __init__(
        self,
        positive_work: bool,
        linearised: bool,
        substeps: int,
        n_knots: int,
        formulation: str = "bilinear",
        tolerances: str = "strict",
    ):
        if formulation not in ("bilinear", "split"):
            raise ValueError(f"unknown formulation {formulation!r}")
        self.positive_work, self.n_knots, self.substeps = positive_work, n_knots, substeps
        self.formulation = formulation
        n, s = n_knots, substeps
        self.interval = _interval(linearised, n, s)
        U = ca.MX.sym("U", 1, n)
        X = ca.MX.sym("X", 2, n + 1)  # states at the knots
        p = ca.MX.sym("p", 4)
        xs = self.interval.map(n)(X[:, :-1], U, ca.repmat(p, 1, n))  # 2 × (n·s)
        ends = xs[:, s - 1 :: s]  # state at the end of each interval
        g = [ca.vec(ends - X[:, 1:])]  # continuity
        lbg, ubg = [np.zeros(2 * n)], [np.zeros(2 * n)]
        if positive_work:
            # At the end of every substep, bar the last one (ω(T) = 0 is imposed): u_k·ω_j ≥ 0,
            # or ω_j ≥ 0 with u_k ≥ 0 as bounds (`solve`).
            omega = xs[1, :-1]
            rows = (
                omega
                if formulation == "split"
                else (ca.kron(U, ca.DM.ones(1, s)) * xs[1, :])[:, :-1]
            )
            g.append(rows.T)
            lbg.append(np.zeros(n * s - 1))
            ubg.append(np.full(n * s - 1, np.inf))
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        w = ca.veccat(U, X)
        nlp = {"x": w, "p": p, "f": ca.sumsqr(U) / n, "g": ca.vertcat(*g)}
        opts = {"expand": True, "print_time": False, "ipopt": dict(TOLERANCES[tolerances])}
        self.nlpsol = ca.nlpsol("min_rms", "ipopt", nlp, opts)
        self._split = ca.Function("split", [w], [U, X])
        # Single-shooting replay of the torques, to check the optimum independently.
        x0, Us = ca.MX.sym("x0", 2), ca.MX.sym("U", 1, n)
        traj, xk = [], x0
        for k in range(n):
            xk_s = self.interval(xk, Us[k], p)
            traj.append(xk_s)
            xk = xk_s[:, -1]
        self.replay = ca.Function("replay", [x0, Us, p], [ca.horzcat(*traj)]).expand()

    def initial_guess(self, theta0: float, thetaT: float, T: float) -> np.ndarray:
        """Smooth rest-to-rest guess: θ on a cosine ramp, its ω, and zero / small positive torques."""
        n = self.n_knots
        t = np.linspace(0.0, 1.0, n + 1)
        theta = theta0 + (thetaT - theta0) * (1 - np.cos(np.pi * t)) / 2
        omega = (thetaT - theta0) * np.pi / (2 * T) * np.sin(np.pi * t)
        u = np.full(n, 0.5 if self.positive_work else 0.0)
        return np.concatenate([u, np.column_stack([theta, omega]).ravel()])

    def consistent_start(
        self, u, freq_factor, *, g=9.8, length_m=0.365, mass_kg=12.88, theta0_deg=-20.0
    ):
        """A start point from knot torques `u` and the knot states they produce (a
        multiple-shooting start on which every continuity row holds), e.g. jaxswing's own."""
        s = self.substeps
        T = math.pi / (freq_factor * math.sqrt(g / length_m))
        p = np.array([T, g, length_m, mass_kg])
        x0 = np.array([math.radians(theta0_deg), 0.0])
        fine = np.asarray(self.replay(x0, np.asarray(u)[None, :], p))  # 2 × (n·s)
        knots = np.column_stack([x0, fine[:, s - 1 :: s]])  # 2 × (n + 1)
        return np.concatenate([np.asarray(u, float), knots.T.ravel()])

    def solve(
        self,
        freq_factor,
        *,
        g=9.8,
        length_m=0.365,
        mass_kg=12.88,
        theta0_deg=-20.0,
        thetaT_deg=30.0,
        x_init=None,
    ) -> dict:
        """Solve one problem; returns torques, knot states, cost, success and timing."""
        n = self.n_knots
        T = math.pi / (freq_factor * math.sqrt(g / length_m))  # 1/(k·NF), NF = √(g/L)/π
        p = np.array([T, g, length_m, mass_kg])
        x0 = np.array([math.radians(theta0_deg), 0.0])
        xT = np.array([math.radians(thetaT_deg), 0.0])
        lbx = np.full(3 * n + 2, -np.inf)
        ubx = np.full(3 * n + 2, np.inf)
        lbx[n : n + 2] = ubx[n : n + 2] = x0  # X[:, 0]
        lbx[-2:] = ubx[-2:] = xT  # X[:, n]
        if self.positive_work and self.formulation == "split":
            lbx[:n] = 0.0
        if x_init is None:
            x_init = self.initial_guess(x0[0], xT[0], T)
        t0 = time.perf_counter()
        sol = self.nlpsol(x0=x_init, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        solve_time = time.perf_counter() - t0
        stats = self.nlpsol.stats()
        U, X = (np.asarray(a) for a in self._split(sol["x"]))
        u = U.ravel()
        fine = np.asarray(self.replay(x0, U, p))  # 2 × (n·s), single shooting from x0
        cost = float(sol["f"])
        return {
            "torque_nm": u,
            "rms_torque_nm": math.sqrt(max(cost, 0.0)),
            "cost": cost,
            "success": bool(stats["success"]),
            "return_status": stats["return_status"],
            "iterations": int(stats["iter_count"]),
            "theta_rad": X[0],
            "omega_rad_s": X[1],
            "omega_substeps_rad_s": fine[1].reshape(n, self.substeps),
            "terminal_error": fine[:, -1] - xT,
            "swing_time_s": T,
            "solve_time_s": solve_time,
            "x_opt": np.asarray(sol["x"]).ravel(),
        }


@functools.cache
def build_solver(
    positive_work: bool = False,
    *,
    n_knots: int = 20,
    substeps: int = 20,
    linearised: bool = False,
    formulation: str = "bilinear",
    tolerances: str = "strict",
) -> MinRmsSolver:
    """The cached solver for one configuration (build once, re-solve with new parameters)."""
    return MinRmsSolver(
        bool(positive_work), bool(linearised), int(substeps), int(n_knots), formulation, tolerances
    )


def solve_min_rms(
    freq_factor,
    positive_work=False,
    *,
    n_knots=20,
    substeps=20,
    linearised=False,
    g=9.8,
    length_m=0.365,
    mass_kg=12.88,
    **kwargs,
) -> dict:
    """Minimum-RMS torques for the forward swing at frequency factor `freq_factor`."""
    solver = build_solver(positive_work, n_knots=n_knots, substeps=substeps, linearised=linearised)
    return solver.solve(freq_factor, g=g, length_m=length_m, mass_kg=mass_kg, **kwargs)
