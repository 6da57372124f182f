"""Figures for people: torque against angle, as in the paper's Figs. 4–9, and Table 1's map.

Each figure function draws and writes one PNG from plain arrays, and returns the figure.
[`draw_later`][] queues one for the figure thread, so that a sweep's solvers run while its
figures are drawn (0.6–1 s of Python each on a 2-core machine, 20 of them in a default run);
[`wait`][] collects them. The figures are `matplotlib.figure.Figure`s, never pyplot's global
state, so that a thread may draw them. Legends sit outside the axes, so that none covers a
curve.
"""

from __future__ import annotations

import concurrent.futures

import matplotlib
import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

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
    fig.savefig(path, dpi=120)
    return fig


def _figure(width, height):
    # Constrained layout makes room for legends placed outside the axes.
    return Figure(figsize=(width, height), layout="constrained")


def _legend_outside(ax, **kwargs):
    """The legend to the right of the axes, where it cannot cover a curve."""
    return ax.legend(
        loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False, **kwargs
    )


def torque_vs_angle(curves, title, path):
    """One line per curve: `curves` is a list of (label, angle_deg, torque_nm)."""
    fig = _figure(7, 4)
    ax = fig.subplots()
    for label, angle_deg, torque_nm in curves:
        ax.step(np.asarray(angle_deg), np.asarray(torque_nm), where="post", label=label, marker=".")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("hip angle θ at knot start (deg, flexion +)")
    ax.set_ylabel("torque (N·m, flexion +)")
    ax.set_title(title)
    _legend_outside(ax, fontsize=8)
    ax.grid(alpha=0.3)
    return _write(fig, path)


def tradeoff(series, path):
    """RMS τ_b against motor effort across weights: `series` is (label, effort, rms_bio, w)."""
    fig = _figure(7, 4)
    ax = fig.subplots()
    for label, effort, rms_bio, weights in series:
        ax.plot(effort, rms_bio, marker="o", label=label)
        for x, y, w in zip(effort, rms_bio, weights):
            ax.annotate(f"{w:g}", (x, y), fontsize=6, textcoords="offset points", xytext=(3, 3))
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_xlabel("motor effort τ_mᵀτ_m/Δt (N²·m²/s)")
    ax.set_ylabel("RMS biological torque (N·m)")
    ax.set_title("Eq. 3 trade-off across weights w (labels)")
    _legend_outside(ax, fontsize=8)
    ax.grid(alpha=0.3)
    return _write(fig, path)


def muscle_swing(t_s, curves, title, path):
    """Muscle states over a swing: `curves` maps a panel name to [(label, values)]."""
    fig = _figure(7.5, 2.0 * len(curves))
    axes = np.atleast_1d(fig.subplots(len(curves), 1, sharex=True))
    for ax, (panel, lines) in zip(axes, curves.items()):
        for label, values in lines:
            ax.plot(t_s, values, label=label)
        ax.set_ylabel(panel, fontsize=8)
        ax.grid(alpha=0.3)
        _legend_outside(ax, fontsize=7)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    return _write(fig, path)


# How each of a family figure's three curves is drawn; the colour says the frequency.
_FIT_STYLES = {
    "discrete optimum": {"lw": 1.0, "ls": "-", "alpha": 0.6},
    "fit": {"lw": 1.2, "ls": "--"},
    "re-optimised": {"lw": 2.0, "ls": "-"},
}


def family_fits(panels, title, path):
    """A family over the discrete optima, one panel per work mode: `panels` is a list of
    (title, curves), each curve (label, (angle_deg, optimum_nm), fit_label, grid_deg,
    fit_nm, reoptimised_nm): the optimum along its trajectory, the fit and the re-optimised
    profile on an angle grid.

    A colour per curve (frequency) and a line style per kind keep the legends short: each
    panel's names its curves and their `fit_label` below the panel, and one legend beside
    the panels names the styles, so that no legend sits on the data."""
    fig = _figure(11, 5)
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharey=True))
    for ax, (panel_title, curves) in zip(axes, panels):
        handles = []
        for i, (label, (th, tq), fit_label, grid, fit_nm, reopt_nm) in enumerate(curves):
            color = f"C{i}"
            ax.plot(th, tq, color=color, **_FIT_STYLES["discrete optimum"])
            ax.plot(grid, fit_nm, color=color, **_FIT_STYLES["fit"])
            handles.append(
                ax.plot(
                    grid,
                    reopt_nm,
                    color=color,
                    label=f"{label}: {fit_label}",
                    **_FIT_STYLES["re-optimised"],
                )[0]
            )
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_title(panel_title)
        ax.set_xlabel("hip angle θ (deg)")
        ax.grid(alpha=0.3)
        ax.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.16),
            ncol=2,
            fontsize=8,
            frameon=False,
        )
    axes[0].set_ylabel("torque (N·m)")
    styles = [
        Line2D([], [], color="0.2", label=kind, **style) for kind, style in _FIT_STYLES.items()
    ]
    fig.legend(handles=styles, loc="outside right upper", fontsize=8, frameon=False)
    fig.suptitle(title)
    return _write(fig, path)


def _colour_scale(values):
    """A colour map and norm fitted to `values` (NaN ignored), with 0 (no effect) as the
    reference: one-signed data get a one-sided scale from 0 to their extreme, mixed signs a
    diverging scale symmetric about 0, so that equal magnitudes get equal intensity."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return "RdBu", Normalize(-1.0, 1.0)
    lo, hi = min(finite.min(), 0.0), max(finite.max(), 0.0)
    # A limit on a round number, so that the colour bar's ends are readable.
    step = 5.0 if max(-lo, hi) > 10 else 1.0
    lo, hi = step * np.floor(lo / step), step * np.ceil(hi / step)
    if hi <= 0.0:
        return "Reds_r", Normalize(lo if lo < 0 else -step, 0.0)
    if lo >= 0.0:
        return "Blues", Normalize(0.0, hi)
    lim = max(-lo, hi)
    return "RdBu", Normalize(-lim, lim)


def table1_heatmap(grid_pct, paper_pct, rows, columns, path, xlabel=None):
    """Table 1 as two maps side by side, ours and the paper's, on one colour scale fitted to
    both: `grid_pct` (rows × columns) ours, `paper_pct` the paper's, both in percent (NaN
    where a table has no value). `xlabel` names what the columns are."""
    ours = np.asarray(grid_pct, dtype=float)
    theirs = np.asarray(paper_pct, dtype=float)
    cmap, norm = _colour_scale(np.concatenate([ours.ravel(), theirs.ravel()]))
    n_rows, n_cols = ours.shape
    fig = _figure(2.6 + 1.7 * n_cols, 1.4 + 0.42 * n_rows)
    axes = fig.subplots(1, 2, sharey=True)
    colours = matplotlib.colormaps[cmap]
    for ax, values, panel in zip(axes, (ours, theirs), ("ours (simulation)", "paper (Table 1)")):
        masked = np.ma.masked_invalid(values)
        image = ax.imshow(masked, cmap=cmap, norm=norm, aspect="auto")
        ax.set_facecolor("0.92")  # cells without a value
        ax.set_xticks(range(n_cols), columns, fontsize=8)
        ax.set_yticks(range(n_rows), rows)
        ax.tick_params(length=0)
        ax.set_title(panel, fontsize=10)
        if xlabel:
            ax.set_xlabel(xlabel, fontsize=8)
        for r in range(n_rows):
            for c in range(n_cols):
                v = values[r, c]
                if np.isnan(v):
                    ax.text(c, r, "—", ha="center", va="center", fontsize=8, color="0.4")
                    continue
                red, green, blue, _ = colours(norm(v))
                dark = 0.299 * red + 0.587 * green + 0.114 * blue < 0.5
                ax.text(
                    c,
                    r,
                    f"{v:.1f}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if dark else "black",
                )
    fig.colorbar(image, ax=list(axes), label="PR, change in RMS τ_b (%)", shrink=0.9)
    fig.suptitle("Table 1: change in RMS biological torque (eq. 4)", fontsize=11)
    return _write(fig, path)
