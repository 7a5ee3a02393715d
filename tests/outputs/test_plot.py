"""Plots: files are written, are real images with content, and the ellipse maths is right."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from rfgraph.model import Truth
from rfgraph.outputs.plots import ellipse_xy, plot_errors_over_time, plot_top_view
from rfgraph.results import DroneTrajectory, EmitterEstimate, Result, SolverReport


def _scene() -> tuple[Result, list[Truth]]:
    t = np.linspace(0.0, 30.0, 60)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    drones, truths = {}, []
    for k, drone in enumerate(("d1", "d2")):
        p = np.stack([15 * np.cos(0.2 * t + k), 15 * np.sin(0.2 * t + k), 5 + 0 * t], axis=1)
        drones[drone] = DroneTrajectory(drone, "ok", t, p + 0.5, quats, np.full((len(t), 3), 0.3))
        truths += [
            Truth(stamp=s, base_p_m=tuple(x), drone=drone) for s, x in zip(t, p, strict=True)
        ]
    drones["d3"] = DroneTrajectory("d3", "unobservable", t, np.zeros((len(t), 3)), quats)
    emitters = {
        "e1": EmitterEstimate("e1", "ok", np.array([20.0, 20.0, 1.0]), np.diag([4.0, 1.0, 1.0])),
        "e2": EmitterEstimate("e2", "unobservable", reason="no geometry"),
    }
    truths += [Truth(stamp=0.0, base_p_m=(21.0, 19.0, 0.0), emitter="e1")]
    truths += [Truth(stamp=0.0, base_p_m=(-20.0, 5.0, 0.0), emitter="e2")]
    solver = SolverReport("converged", 4, 100.0, 1.0)
    return Result(drones, emitters, solver), truths


def _assert_real_png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 20_000
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 400 and image.shape[1] > 400
    rgb = image[..., :3]
    # Mostly white background, but a real share of drawn pixels.
    drawn = np.mean(np.any(rgb < 0.9, axis=-1))
    assert 0.02 < drawn < 0.6


def test_top_view_with_truth(tmp_path: Path) -> None:
    result, truths = _scene()
    path = plot_top_view(result, tmp_path / "top.png", truths=truths)
    assert path == tmp_path / "top.png"
    _assert_real_png(path)


def test_top_view_without_truth_and_without_anything(tmp_path: Path) -> None:
    result, _ = _scene()
    _assert_real_png(plot_top_view(result, tmp_path / "top.png"))
    empty = Result({}, {}, SolverReport("failed", 0, 0.0, 0.0))
    path = plot_top_view(empty, tmp_path / "empty.png")
    assert path.is_file() and path.stat().st_size > 5_000


def test_errors_over_time(tmp_path: Path) -> None:
    result, truths = _scene()
    path = plot_errors_over_time(result, truths, tmp_path / "errors.png")
    _assert_real_png(path)


def test_errors_over_time_without_overlap_still_draws(tmp_path: Path) -> None:
    result, _ = _scene()
    path = plot_errors_over_time(result, [], tmp_path / "errors.png")
    assert path.is_file() and path.stat().st_size > 5_000


def test_ellipse_of_xy_block() -> None:
    width, height, angle = ellipse_xy(np.diag([4.0, 1.0, 100.0]))
    assert width == pytest.approx(8.0) and height == pytest.approx(4.0)  # 2 * 2 sigma
    assert angle % 180.0 == pytest.approx(0.0, abs=1e-9)
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    r = np.array([[c, -s], [s, c]])
    cov = r @ np.diag([9.0, 0.25]) @ r.T
    width, height, angle = ellipse_xy(cov)
    assert width == pytest.approx(12.0) and height == pytest.approx(2.0)
    assert angle % 180.0 == pytest.approx(30.0)


def test_twelve_drones_have_distinct_colours_and_a_legend_one_per_drone(tmp_path, monkeypatch):
    import matplotlib.colors

    import rfgraph.outputs.plots

    t = np.linspace(0.0, 10.0, 20)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    drones, truths = {}, []
    for k in range(12):
        p = np.stack([t * np.cos(k), t * np.sin(k), 5 + 0 * t], axis=1)
        drones[f"d{k}"] = DroneTrajectory(f"d{k}", "ok", t, p, quats, np.full((len(t), 3), 0.3))
        truths += [
            Truth(stamp=s, base_p_m=tuple(x), drone=f"d{k}") for s, x in zip(t, p, strict=True)
        ]
    result = Result(drones, {}, SolverReport("converged", 4, 100.0, 1.0))
    figures = []
    real_save = rfgraph.outputs.plots._save
    monkeypatch.setattr(
        rfgraph.outputs.plots,
        "_save",
        lambda fig, path, **kw: figures.append(fig) or real_save(fig, path, **kw),
    )
    plot_top_view(result, tmp_path / "top.png", truths=truths)
    plot_errors_over_time(result, truths, tmp_path / "err.png")
    top, err = figures
    solid = [ln for ln in top.axes[0].lines if ln.get_linestyle() == "-"]
    assert len({matplotlib.colors.to_hex(ln.get_color()) for ln in solid}) == 12
    assert len(err.axes[0].get_legend().get_texts()) <= 12 + 1


def test_the_top_view_legend_fits_beside_the_axes_whatever_the_ids(tmp_path, monkeypatch):
    """The top view is laid out from its legend's width (no tight_layout): long ids widen
    the legend, and the axes shrink so that the legend stays inside the figure."""
    import rfgraph.outputs.plots

    t = np.linspace(0.0, 10.0, 20)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    boxes = []
    real_save = rfgraph.outputs.plots._save

    def save(fig, path, **kw):  # the layout is final when the figure is saved
        renderer = fig.canvas.get_renderer()
        legend = fig.axes[0].get_legend().get_window_extent(renderer)
        boxes.append((legend, fig.axes[0].get_window_extent(renderer), fig.bbox))
        return real_save(fig, path, **kw)

    monkeypatch.setattr(rfgraph.outputs.plots, "_save", save)
    for name in ("d0", "uav-7/base_link_with_a_very_long_frame_name"):
        p = np.stack([t * 100.0, -t * 300.0, 5 + 0 * t], axis=1)
        drones = {name: DroneTrajectory(name, "ok", t, p, quats)}
        plot_top_view(
            Result(drones, {}, SolverReport("converged", 4, 1.0, 1.0)), tmp_path / "t.png"
        )
    for legend, axes, figure in boxes:
        assert legend.x1 <= figure.x1 and legend.x0 >= axes.x1  # inside, beside the axes
    assert boxes[1][1].width < boxes[0][1].width  # the long id took room from the axes
