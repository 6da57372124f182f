# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # jaxswing, end to end at small size
#
# The pipeline of the paper in one pass, small enough to run in a couple of minutes on a
# laptop CPU:
#
# 1. the minimum-RMS pendulum optimum across swing frequencies;
# 2. one unassisted and one assisted swing of the muscle-driven leg (eq. 3), and the
#    trade-off between biological torque and motor effort as the weight w moves;
# 3. the fitted profile families (DISMM to the muscle optimum, RMS to the pendulum optimum);
# 4. the fitted DISMM profile exported as JSON and checked by `hardware_bridge check`;
# 5. a short `hardware_bridge run --sim` of that profile and its log.
#
# This file is the reviewed source (jupytext `py:percent`); `explore.ipynb` is generated from
# it with `jupytext --to ipynb notebooks/explore.py`. Files go to `$EXPLORE_OUT` (default: a
# fresh temporary folder). The muscle solver's JIT compile dominates the run time (about a
# minute), so it solves a single small batch.

# %%
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import matplotlib.pyplot as plt
import numpy as np

import jaxswing
from hardware_analysis import bridge_log
from jaxswing.models import N_KNOTS, muscle_states, natural_frequency
from jaxswing.problems import (
    assisted_swing,
    calibrate,
    pendulum_problem,
    solve_eq3,
    solve_pendulum,
    trajectory_of,
)
from jaxswing.profiles import (
    default_limits,
    export_profile,
    family_torque,
    fit_trajectory,
    profile_document,
    trajectory_fit_data,
)

# XLA's settings for the CPU (shorter compiles, the solvers' inner loops compiled whole), which
# XLA reads when JAX first runs something; in a kernel that has run JAX already they do nothing.
jaxswing.enable_fast_compile()
# jaxswing's solvers need float64; a program turns it on once, before any JAX array exists.
jax.config.update("jax_enable_x64", True)
# Compiled and traced programs kept between sessions (`$JAXSWING_CACHE_DIR`, else
# ~/.cache/jaxswing/xla): the next session's first solve skips most of its compile.
jaxswing.enable_compilation_cache()

# Inside Jupyter the inline backend draws the figures; elsewhere without a display, use Agg.
INLINE = "inline" in matplotlib.get_backend()
if not INLINE and not os.environ.get("DISPLAY"):
    plt.switch_backend("Agg")

OUT = Path(os.environ.get("EXPLORE_OUT") or tempfile.mkdtemp(prefix="jaxswing-explore-"))
OUT.mkdir(parents=True, exist_ok=True)
NF_HZ = float(natural_frequency())
print(f"outputs in {OUT}; natural frequency NF = {NF_HZ:.3f} Hz")


def save(fig, name):
    """Save a figure under OUT; outside Jupyter also close it (inline shows, then closes)."""
    fig.tight_layout()
    fig.savefig(OUT / name, dpi=100)
    if not INLINE:
        plt.close(fig)


# %% [markdown]
# ## 1. The pendulum optimum across frequencies
#
# The leg as a rigid pendulum, driven by knot torques (zero-order hold), from rest at θ0 to
# rest at θT in T = 1/(k·NF). Minimum-RMS torque, general work (torques of either sign), at
# four frequency factors k, solved in one vmapped call. Below NF the torque mostly brakes
# gravity's pull; above it the leg must be pushed.

# %%
KS = (0.8, 0.9, 1.1, 1.2)
pendulum = solve_pendulum([pendulum_problem("rms", False, k) for k in KS])
for k, r in zip(KS, pendulum, strict=True):
    print(
        f"k={k}: converged={r['converged']}, iterations={r['iterations']}, "
        f"RMS torque {np.sqrt(np.mean(r['torque_nm'] ** 2)):.2f} N·m"
    )

fig, ax = plt.subplots(figsize=(6, 4))
for k, r in zip(KS, pendulum, strict=True):
    # theta_rad is on the integration grid (one row per knot interval); torque_nm per knot.
    theta_knots = np.degrees(np.asarray(r["theta_rad"]))
    ax.step(theta_knots, r["torque_nm"], where="post", label=f"k = {k}")
ax.axhline(0, color="0.6", lw=0.8)
ax.set_xlabel("hip angle at knot start (deg)")
ax.set_ylabel("torque (N·m)")
ax.set_title("minimum-RMS pendulum optimum (general work)")
ax.legend()
save(fig, "pendulum_optimum.png")

# %% [markdown]
# ## 2. The muscle-driven leg: unassisted and assisted swings, and the weight trade-off
#
# The muscle leg (rectus femoris and biceps femoris, Hill-type, driven by a PID controller)
# is first calibrated so that its unassisted swing reaches θT at T, for k = 0.9. Eq. 3 then
# trades the biological torque against the motor effort,
# min w·∫τ_b² dt + (1 − w)·τ_mᵀτ_m/Δt; the informative weights lie close to 1. Three weights,
# one compiled batch.

# %%
models, report = calibrate([0.9])
model = jax.tree_util.tree_map(lambda x: x[0], models)
print(
    f"calibrated at k=0.9: T = {float(report.swing_time_s[0]):.3f} s, "
    f"meets timing: {bool(report.meets_timing[0])}"
)

WEIGHTS = [0.99, 0.995, 0.999]
results = solve_eq3([model] * len(WEIGHTS), WEIGHTS, [False] * len(WEIGHTS))
for w, r in zip(WEIGHTS, results, strict=True):
    print(
        f"w={w}: converged={r['converged']}, RMS τ_b {r['rms_bio_torque_nm']:.3f} N·m "
        f"(unassisted {r['rms_bio_torque_unassisted_nm']:.3f}), PR {100 * r['pr']:+.1f}%, "
        f"motor effort {r['motor_effort']:.3g} N²·m²/s, "
        f"peak |τ_m| {np.max(np.abs(r['torque_nm'])):.2f} N·m"
    )

fig, ax = plt.subplots(figsize=(5, 4))
effort = [r["motor_effort"] for r in results]
rms_bio = [r["rms_bio_torque_nm"] for r in results]
ax.plot(effort, rms_bio, "o-")
for w, x, y in zip(WEIGHTS, effort, rms_bio, strict=True):
    ax.annotate(f"w={w}", (x, y), textcoords="offset points", xytext=(5, 5))
ax.axhline(results[0]["rms_bio_torque_unassisted_nm"], color="0.5", ls="--", label="unassisted")
ax.set_xlabel("motor effort τ_mᵀτ_m/Δt (N²·m²/s)")
ax.set_ylabel("RMS biological torque τ_b (N·m)")
ax.set_title("weight trade-off (k = 0.9)")
ax.legend()
save(fig, "tradeoff.png")

# %% [markdown]
# The unassisted swing (motor torque zero) against the assisted swing at the default weight
# w = 0.995: the hip angle over time and both muscles' activations. With assistance the
# muscles need less activation for the same swing.

# %%
ASSIST = results[WEIGHTS.index(0.995)]
swings = {
    "unassisted": assisted_swing(model, jnp.zeros(N_KNOTS)),
    "assisted, w = 0.995": assisted_swing(model, jnp.asarray(ASSIST["torque_nm"])),
}
fig, (ax_theta, ax_rf, ax_bf) = plt.subplots(1, 3, figsize=(13, 3.8), sharex=True)
for label, traj in swings.items():
    t = np.ravel(traj.t)
    activation = np.asarray(muscle_states(traj, model).activation)
    ax_theta.plot(t, np.degrees(np.ravel(traj.state[..., 0])), label=label)
    ax_rf.plot(t, np.ravel(activation[..., 0]), label=label)
    ax_bf.plot(t, np.ravel(activation[..., 1]), label=label)
ax_theta.set_ylabel("hip angle θ (deg)")
ax_rf.set_ylabel("activation")
ax_rf.set_title("rectus femoris (flexor)")
ax_bf.set_title("biceps femoris (extensor)")
for ax in (ax_theta, ax_rf, ax_bf):
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=8)
save(fig, "swings.png")

# %% [markdown]
# ## 3. The fitted families
#
# The hardware plays torque as a function of the hip angle, so each discrete optimum is
# fitted by a family τ(θ): DISMM (piecewise linear) to the assisted muscle optimum at
# w = 0.995, and RMS to the k = 0.9 pendulum optimum. The fit minimises the time-weighted
# squared mismatch over the forward swing (points where the leg moves backward get no
# weight); its RMSE is in N·m.

# %%
assisted_traj = swings["assisted, w = 0.995"]
pendulum_traj = trajectory_of(
    jnp.asarray(pendulum[KS.index(0.9)]["torque_nm"]), pendulum_problem("rms", False, 0.9)
)
cases = {
    "DISMM ← muscle optimum (w = 0.995)": ("dismm", assisted_traj),
    "RMS ← pendulum optimum (k = 0.9)": ("rms", pendulum_traj),
}
fits = {}
fig, axes = plt.subplots(1, 2, figsize=(11, 4))
for ax, (label, (family, traj)) in zip(axes, cases.items(), strict=True):
    fit = fits[family] = fit_trajectory(family, traj)
    print(f"{label}: RMSE {fit.rmse_nm:.3f} N·m, params {fit.params}")
    angle, torque, weight = trajectory_fit_data(traj)
    fwd = weight > 0
    ax.plot(angle[fwd], torque[fwd], ".", ms=3, color="0.5", label="discrete optimum")
    grid = np.linspace(angle[fwd].min(), angle[fwd].max(), 300)
    ax.plot(grid, family_torque(family, fit.params_vec, grid), "C3", lw=2, label=family.upper())
    ax.set_title(f"{label}\nRMSE {fit.rmse_nm:.3f} N·m", fontsize=10)
    ax.set_xlabel("hip angle (deg)")
    ax.set_ylabel("torque (N·m)")
    ax.legend(fontsize=8)
save(fig, "fits.png")

# %% [markdown]
# ## 4. Export the DISMM profile and check it with the bridge
#
# The fitted parameters become a profile document (schema `jaxswing.profile/1`), validated by
# the bridge's own validator before it is written, with the default limits (torque clamp a
# margin above the profile's peak, angle window 5° beyond the swing). `hardware_bridge check
# --json` then reports the curve it would command in FORWARD.

# %%
dismm = fits["dismm"]
doc = profile_document(
    None,
    "dismm",
    False,
    0.9,
    0.9 * NF_HZ,
    dismm.params,
    limits=default_limits("dismm", dismm.params),
    provenance={"model": "muscle", "cost": "eq3", "w": 0.995, "pr_sim": ASSIST["pr"]},
)
profile_path = export_profile(OUT / "profiles", doc)
print(f"wrote {profile_path}")

check = subprocess.run(
    [sys.executable, "-m", "hardware_bridge", "check", str(profile_path), "--json"],
    capture_output=True,
    text=True,
    check=True,
)
checked = json.loads(check.stdout)
print({k: v for k, v in checked.items() if k != "curve"})

fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(checked["curve"]["angle_deg"], checked["curve"]["torque_nm"], label="hardware_bridge check")
grid = np.asarray(checked["curve"]["angle_deg"])
ax.plot(grid, family_torque("dismm", dismm.params_vec, grid), "--", label="jaxswing family")
ax.axhline(0, color="0.6", lw=0.8)
ax.set_xlabel("hip angle (deg)")
ax.set_ylabel("commanded torque in FORWARD (N·m)")
ax.set_title(f"{checked['name']} as the bridge reads it (clamp {checked['clamp_nm']:.2f} N·m)")
ax.legend()
save(fig, "bridge_check.png")

# %% [markdown]
# ## 5. A short simulated run and its log
#
# `hardware_bridge run --sim` plays the profile on a simulated AK70-10 and leg (virtual CAN)
# for two seconds at 500 Hz and logs every cycle. The torque is commanded only in FORWARD,
# as the profile's torque at the measured angle (clamped, rate limited). `--sim-clock simulated`
# runs it on simulated time: the same cycles whatever else the computer is doing.

# %%
log_path = OUT / "sim_run.csv"
command = [sys.executable, "-m", "hardware_bridge", "run", str(profile_path), "--sim"]
command += ["--sim-clock", "simulated", "--duration", "2", "--log", str(log_path)]
run = subprocess.run(command, capture_output=True, text=True, check=True)
print(next(line for line in run.stderr.splitlines() if "stats:" in line))

log = bridge_log.load_log(log_path)
print(f"{len(log.t_s)} cycles, {int(log.forward.sum())} in FORWARD")

fig, (ax_t, ax_c) = plt.subplots(1, 2, figsize=(12, 4))
ax_t.plot(log.t_s, log.angle_deg, lw=1, label="angle")
ax_t.fill_between(
    log.t_s,
    np.nanmin(log.angle_deg),
    np.nanmax(log.angle_deg),
    where=log.forward,
    color="C2",
    alpha=0.15,
    label="FORWARD",
)
ax_t.set_xlabel("time (s)")
ax_t.set_ylabel("hip angle (deg)")
ax_t.set_title("angle over time")
ax_t.legend(fontsize=8)
fwd = log.forward & np.isfinite(log.angle_deg)
ax_c.plot(log.angle_deg[fwd], log.torque_cmd_nm[fwd], ".", ms=3, label="commanded (FORWARD)")
ax_c.plot(grid, checked["curve"]["torque_nm"], "k", lw=1, label="profile (clamped)")
ax_c.set_xlabel("hip angle (deg)")
ax_c.set_ylabel("torque (N·m)")
ax_c.set_title("commanded torque vs angle in FORWARD")
ax_c.legend(fontsize=8)
save(fig, "sim_run.png")

# %% [markdown]
# The same log through `jaxswing.bridge_log.analyse`: cycle timing, faults, and the check that
# the command in FORWARD is the clamped profile (rows still ramping under the rate limit are
# left out). It also writes its own summary JSON and figure next to the log. (Its figure is
# drawn with Agg, so this is the last cell.)

# %%
summary = bridge_log.analyse(log_path, profile_path, OUT / "bridge_log")
timing, torque_check = summary["timing"], summary["torque"]
print(
    f"{timing['cycles']} cycles at {timing['nominal_rate_hz']:g} Hz, "
    f"overruns {timing['overruns']}, faults: {summary['faults']['fault_rows']} rows"
)
print(
    f"command matches the profile on {100 * torque_check['cmd_match_fraction']:.1f}% "
    f"of {torque_check['compared_rows']} FORWARD rows "
    f"({torque_check['ramping_rows']} ramping rows left out)"
)
print("files:", sorted(p.name for p in (OUT / "bridge_log").iterdir()))
