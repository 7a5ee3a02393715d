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


def _capture(monkeypatch) -> list:
    import rfgraph.outputs.plots

    figures: list = []
    real_save = rfgraph.outputs.plots._save
    monkeypatch.setattr(
        rfgraph.outputs.plots,
        "_save",
        lambda fig, path, **kw: figures.append(fig) or real_save(fig, path, **kw),
    )
    return figures


def _km_scene(emitter_sigma_m: float) -> tuple[Result, list[Truth]]:
    """A drone flying 1 km out; emitters at the map's right and top edges."""
    t = np.linspace(0.0, 100.0, 50)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    p = np.stack([10.0 * t, 3.0 * t, 20 + 0 * t], axis=1)
    cov6 = np.diag([1e-4, 1e-4, 1e-4, 4.0, 1.0, 1.0])
    drone = DroneTrajectory("d1", "ok", t, p, quats, np.full((len(t), 3), 1.0), cov6)
    cov = np.diag([emitter_sigma_m**2, (0.5 * emitter_sigma_m) ** 2, 1.0])
    emitters = {
        "east_edge_emitter": EmitterEstimate(
            "east_edge_emitter", "ok", np.array([1000.0, 0.0, 0.0]), cov
        ),
        "north": EmitterEstimate("north", "ok", np.array([0.0, 300.0, 0.0]), cov),
    }
    truths = [Truth(stamp=0.0, base_p_m=(1002.0, 1.0, 0.0), emitter="east_edge_emitter")]
    return Result({"d1": drone}, emitters, SolverReport("converged", 3, 1.0, 1.0)), truths


def test_emitter_labels_stay_inside_the_axes(tmp_path, monkeypatch) -> None:
    figures = _capture(monkeypatch)
    result, truths = _km_scene(2.0)
    plot_top_view(result, tmp_path / "top.png", truths=truths)
    (fig,) = figures
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()  # saved and closed: a canvas again
    fig.draw(renderer)
    ax = fig.axes[0]
    box = ax.get_window_extent(renderer)
    labels = [t for t in ax.texts if "σ3d" in t.get_text()]
    assert len(labels) == 2
    for text in labels:
        e = text.get_window_extent(renderer)
        assert box.x0 <= e.x0 and e.x1 <= box.x1 and box.y0 <= e.y0 and e.y1 <= box.y1


def test_small_ellipses_get_a_zoom_panel_each(tmp_path, monkeypatch) -> None:
    figures = _capture(monkeypatch)
    small, truths = _km_scene(2.0)  # a 8 m ellipse on a 1 km map
    plot_top_view(small, tmp_path / "small.png", truths=truths)
    large, _ = _km_scene(60.0)
    plot_top_view(large, tmp_path / "large.png", truths=truths)
    with_zoom, without = figures
    assert len(without.axes) == 1
    zooms = with_zoom.axes[1:]
    assert [z.get_title() for z in zooms] == [
        "east_edge_emitter (σ3d 2.4 m)",  # sqrt(4 + 1 + 1): the terminal's sigma3d_m
        "north (σ3d 2.4 m)",
    ]
    east = zooms[0]
    (ellipse,) = [p for p in east.patches if tuple(p.center) == (1000.0, 0.0)]
    x0, x1 = east.get_xlim()
    assert x0 < 1000.0 - ellipse.width / 2 and 1000.0 + ellipse.width / 2 < x1
    assert x0 < 1002.0 < x1  # the truth is in the zoom too


def test_the_way_home_is_drawn_with_distance_and_sigma(tmp_path, monkeypatch) -> None:
    from rfgraph.estimation.home import home_at

    figures = _capture(monkeypatch)
    result, truths = _km_scene(2.0)
    plot_top_view(result, tmp_path / "top.png", truths=truths)
    ax = figures[0].axes[0]
    arrows = [t for t in ax.texts if getattr(t, "arrow_patch", None) is not None]
    assert len(arrows) == 1
    assert tuple(arrows[0].xy) == (0.0, 0.0)  # pointing at the base
    traj = result.drones["d1"]
    h = home_at(traj.base_p_body_m[-1], traj.base_q_body_xyzw[-1], traj.final_covariance)
    label = f"d1 home {h.distance_m:.0f} ± {h.sigma_distance_m:.2g} m"
    assert label in [t.get_text() for t in ax.texts]


def test_errors_plot_names_one_sigma_and_its_legend_handles_are_small(tmp_path, monkeypatch):
    figures = _capture(monkeypatch)
    result, truths = _scene()
    plot_errors_over_time(result, truths, tmp_path / "errors.png")
    (fig,) = figures
    for ax in fig.axes:
        legend = ax.get_legend()
        texts = [t.get_text() for t in legend.get_texts()]
        assert "σ3d = sqrt(tr P), expected error" in texts
        for handle in legend.legend_handles:
            if hasattr(handle, "get_markersize") and handle.get_marker() not in (None, "None", ""):
                assert handle.get_markersize() <= 12
