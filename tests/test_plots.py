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


def _legends_clear_of_axes(fig):
    """Every legend's box is clear of every axes' data area (in display pixels, as laid out
    when the figure was written)."""
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    assert legends
    for legend in legends:
        box = legend.get_window_extent()
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent()), legend


def _fit_panel(label, shift):
    angle = np.linspace(-20.0, 30.0, 41)
    optimum = (angle, np.cos(angle / 10) + shift)
    return (label, optimum, "fit (RMSE 0.10 N·m)", angle, angle / 10 + shift, angle / 20)


def test_figures_are_written_with_their_legends_off_the_data(tmp_path):
    angle = np.linspace(-20.0, 30.0, 20)
    curves = [(f"{p}% NF", angle, np.sin(angle / 10 + i)) for i, p in enumerate((80, 90, 110))]
    figures = {
        "torque.png": plots.torque_vs_angle(curves, "t", tmp_path / "torque.png"),
        "fits.png": plots.family_fits(
            [("general", [_fit_panel("80% NF", 0.0), _fit_panel("120% NF", 1.0)])] * 2,
            "fits",
            tmp_path / "fits.png",
        ),
        "tradeoff.png": plots.tradeoff(
            [("general", [1.0, 20.0], [5.0, 3.0], [0.9, 0.99])], tmp_path / "tradeoff.png"
        ),
        "muscle.png": plots.muscle_swing(
            np.linspace(0.0, 0.7, 50),
            {"activation": [("RF", np.linspace(0, 1, 50)), ("BF", np.linspace(1, 0, 50))]},
            "m",
            tmp_path / "muscle.png",
        ),
    }
    for name, fig in figures.items():
        assert (tmp_path / name).stat().st_size > 5000
        _legends_clear_of_axes(fig)


@pytest.mark.parametrize(
    "ours",
    [
        [[-40.0, -17.0], [-10.0, np.nan]],  # one-signed, a cell missing
        [[-40.0, 12.0], [3.0, -1.0]],  # both signs
    ],
)
def test_table1_heatmap_puts_both_tables_on_one_scale(tmp_path, ours):
    paper = [[-37.0, -20.7], [np.nan, -8.9]]
    path = tmp_path / "table1.png"
    fig = plots.table1_heatmap(ours, paper, ["RMS", "PKK"], ["80%", "120%"], path, "k")
    assert path.stat().st_size > 5000
    images = [ax.get_images()[0] for ax in fig.axes if ax.get_images()]
    assert len(images) == 2
    low, high = images[0].norm.vmin, images[0].norm.vmax
    assert (low, high) == (images[1].norm.vmin, images[1].norm.vmax)
    data = np.array([ours, paper], dtype=float)
    assert low <= np.nanmin(data) and np.nanmax(data) <= high
    # Fitted to the data: the scale reaches no further than the next round number.
    assert high - low <= 2 * (np.nanmax(np.abs(data)) + 5)
