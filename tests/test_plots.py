"""The figure thread: queued figures are written, and a failed one is reported."""

import numpy as np
import pytest

from jaxswing.pipeline import _plots as plots


def test_queued_figures_are_written_by_wait(tmp_path):
    angle = np.linspace(-20.0, 30.0, 20)
    for i in range(3):
        plots.draw_later(
            plots.torque_vs_angle,
            [("80% NF", angle, np.sin(angle + i))],
            "t",
            tmp_path / f"{i}.png",
        )
    plots.wait()
    for i in range(3):
        assert (tmp_path / f"{i}.png").stat().st_size > 5000


def test_a_failed_figure_raises_at_wait(tmp_path):
    missing = tmp_path / "no such folder" / "x.png"
    plots.draw_later(plots.tradeoff, [("a", [1.0, 2.0], [3.0, 4.0], [0.9, 0.99])], missing)
    with pytest.raises(FileNotFoundError):
        plots.wait()
    plots.wait()  # nothing left queued
