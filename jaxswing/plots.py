"""Figures for people: torque against angle, as in the paper's Figs. 4, 6 and 8."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def torque_vs_angle(curves, title, path):
    """One line per curve: `curves` is a list of (label, angle_deg, torque_nm)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, angle_deg, torque_nm in curves:
        ax.step(np.asarray(angle_deg), np.asarray(torque_nm), where="post", label=label, marker=".")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("hip angle θ at knot start (deg, flexion +)")
    ax.set_ylabel("torque (N·m, flexion +)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tradeoff(series, path):
    """RMS τ_b against motor effort across weights: `series` is (label, effort, rms_bio, w)."""
    fig, ax = plt.subplots(figsize=(6, 4))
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def muscle_swing(t_s, curves, title, path):
    """Muscle states over a swing: `curves` maps a panel name to [(label, values)]."""
    fig, axes = plt.subplots(len(curves), 1, figsize=(6, 2.0 * len(curves)), sharex=True)
    for ax, (panel, lines) in zip(np.atleast_1d(axes), curves.items()):
        for label, values in lines:
            ax.plot(t_s, values, label=label)
        ax.set_ylabel(panel, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
