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
