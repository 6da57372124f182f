"""Figures for people: torque against angle, as in the paper's Figs. 4–9, and Table 1's map.

Each figure function draws and writes one PNG from plain arrays. [`draw_later`][] queues
one for the figure thread, so that a sweep's solvers run while its figures are drawn (0.6–1 s
of Python each on a 2-core machine, 20 of them in a default run); [`wait`][] collects them. The
figures are `matplotlib.figure.Figure`s, never pyplot's global state, so that a thread may
draw them.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np
from matplotlib.figure import Figure

_THREAD = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="figures")
_QUEUED: list[concurrent.futures.Future] = []


def draw_later(figure, *args):
    """Queue `figure(*args)` (a figure function of this module) for the figure thread."""
    _QUEUED.append(_THREAD.submit(figure, *args))


def wait():
    """Wait until every queued figure is written; raise the first one that failed."""
    while _QUEUED:
        _QUEUED.pop(0).result()


def _write(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def torque_vs_angle(curves, title, path):
    """One line per curve: `curves` is a list of (label, angle_deg, torque_nm)."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for label, angle_deg, torque_nm in curves:
        ax.step(np.asarray(angle_deg), np.asarray(torque_nm), where="post", label=label, marker=".")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("hip angle θ at knot start (deg, flexion +)")
    ax.set_ylabel("torque (N·m, flexion +)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _write(fig, path)


def tradeoff(series, path):
    """RMS τ_b against motor effort across weights: `series` is (label, effort, rms_bio, w)."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for label, effort, rms_bio, weights in series:
        ax.plot(effort, rms_bio, marker="o", label=label)
        for x, y, w in zip(effort, rms_bio, weights):
            ax.annotate(f"{w:g}", (x, y), fontsize=6, textcoords="offset points", xytext=(3, 3))
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_xlabel("motor effort τ_mᵀτ_m/Δt (N²·m²/s)")
    ax.set_ylabel("RMS biological torque (N·m)")
    ax.set_title("Eq. 3 trade-off across weights w (labels)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _write(fig, path)


def muscle_swing(t_s, curves, title, path):
    """Muscle states over a swing: `curves` maps a panel name to [(label, values)]."""
    fig = Figure(figsize=(6, 2.0 * len(curves)))
    axes = np.atleast_1d(fig.subplots(len(curves), 1, sharex=True))
    for ax, (panel, lines) in zip(axes, curves.items()):
        for label, values in lines:
            ax.plot(t_s, values, label=label)
        ax.set_ylabel(panel, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    _write(fig, path)


def family_fits(panels, title, path):
    """A family over the discrete optima, one panel per work mode: `panels` is a list of
    (title, curves), each curve (label, (angle_deg, optimum_nm), fit_label, grid_deg,
    fit_nm, reoptimised_nm): the optimum along its trajectory, the fit and the re-optimised
    profile on an angle grid."""
    fig = Figure(figsize=(11, 4))
    axes = fig.subplots(1, len(panels), sharey=True)
    for ax, (panel_title, curves) in zip(np.atleast_1d(axes), panels):
        for label, (th, tq), fit_label, grid, fit_nm, reopt_nm in curves:
            line = ax.plot(th, tq, lw=1, alpha=0.6, label=f"{label} discrete optimum")[0]
            color = line.get_color()
            ax.plot(grid, fit_nm, "--", color=color, label=f"{label} {fit_label}")
            ax.plot(grid, reopt_nm, "-", lw=2, color=color, label=f"{label} re-optimised")
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_title(panel_title)
        ax.set_xlabel("hip angle θ (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    np.atleast_1d(axes)[0].set_ylabel("torque (N·m)")
    fig.suptitle(title)
    _write(fig, path)


def table1_heatmap(grid_pct, paper_pct, rows, columns, path):
    """Table 1 as a map: `grid_pct` (rows × columns) ours, `paper_pct` the paper's (NaN where
    it has none), both in percent."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    im = ax.imshow(grid_pct, cmap="RdBu", vmin=-60, vmax=60)
    ax.set_xticks(range(len(columns)), columns)
    ax.set_yticks(range(len(rows)), rows)
    for r in range(len(rows)):
        for c in range(len(columns)):
            paper_value = paper_pct[r][c]
            text = f"{grid_pct[r][c]:.1f}%" + (
                "" if np.isnan(paper_value) else f"\n({paper_value:.1f}%)"
            )
            ax.text(c, r, text, ha="center", va="center", fontsize=7)
    fig.colorbar(im, label="PR, change in RMS τ_b (%)")
    ax.set_title("Table 1: ours (paper in brackets)")
    _write(fig, path)
