"""Figures of an estimate: a top view of the flight and the errors against truth over time.

Matplotlib with the non-interactive ``Agg`` backend (figures are written to files, nothing
is displayed). Positions are in the base frame, metres; times in seconds from the first
stamp of the flight.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, ParamSpec, TypeVar, cast

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from rfgraph.evaluation.metrics import emitter_errors_m, position_errors_m, truth_tracks  # noqa: E402
from rfgraph.model import Truth  # noqa: E402
from rfgraph.outputs.clock_plot import plot_clock_offsets  # noqa: E402
from rfgraph.results import Result  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

_DPI = 120

_P = ParamSpec("_P")
_R = TypeVar("_R")


def _plain_text(plot: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``plot`` with mathtext off: ids are the log's strings, and one like ``tx$1$`` or
    ``a$b^$`` must be drawn as written, not parsed as TeX (a parse error loses the figure)."""

    @functools.wraps(plot)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with plt.rc_context({"text.parse_math": False}):
            return plot(*args, **kwargs)

    return wrapper


def ellipse_xy(covariance_m2: np.ndarray, n_sigma: float = 2.0) -> tuple[float, float, float]:
    """Width, height (full axes, m) and angle (degrees) of the n-sigma ellipse of the x-y block.

    Args:
        covariance_m2: (3, 3) or (2, 2) covariance, m^2; only the x-y block is used.
        n_sigma: the ellipse's half-axes are ``n_sigma * sqrt(eigenvalue)``.
    """
    block = np.asarray(covariance_m2, dtype=float)[:2, :2]
    eigenvalues, vectors = np.linalg.eigh(0.5 * (block + block.T))
    half = n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    angle = float(np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1])))
    return 2.0 * float(half[1]), 2.0 * float(half[0]), angle


def drone_colours(drones: Iterable[str]) -> dict[str, tuple[float, ...]]:
    """One colour per drone, all distinct: the default 10-colour cycle up to 10 drones,
    ``tab20`` up to 20, evenly spaced hues beyond (the cycle alone repeats from the 11th
    drone, and two drones of one colour cannot be told apart). Same drone, same colour in
    every figure of one result."""
    names = sorted(drones)
    n = len(names)
    if n <= 10:
        cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        colours = [matplotlib.colors.to_rgba(c) for c in cycle[:n]]
        if len(colours) < n:  # a user's style with a shorter cycle
            colours = [plt.get_cmap("tab10")(i) for i in range(n)]
    elif n <= 20:
        colours = [plt.get_cmap("tab20")(i) for i in range(n)]
    else:
        colours = [plt.get_cmap("hsv")(i / n) for i in range(n)]
    return dict(zip(names, colours, strict=True))


def _t0(result: Result) -> float:
    stamps = [float(t.stamps_s[0]) for t in result.drones.values() if len(t.stamps_s)]
    return min(stamps) if stamps else 0.0


def sigma3d_m(covariance_m2: np.ndarray | None) -> float:
    """sqrt(trace P), m: the one scalar sigma rfgraph shows (the terminal's ``sigma3d_m``,
    the errors plot's expected error, the Foxglove labels); NaN without a covariance."""
    if covariance_m2 is None:
        return float("nan")
    return float(np.sqrt(max(np.trace(np.asarray(covariance_m2, dtype=float)), 0.0)))


_EST = "tab:red"


def _emitter_label(name: str, covariance_m2: np.ndarray | None) -> str:
    sigma = sigma3d_m(covariance_m2)
    return name if not np.isfinite(sigma) else f"{name} (σ3d {sigma:.2g} m)"


def _draw_emitters(
    ax: Axes, result: Result, truth_emitters: dict[str, np.ndarray], *, labels: bool = True
) -> list:
    """Estimates (cross, 2-sigma ellipse, label), truths (hollow star); returns the labels."""
    first_est, first_truth = True, True
    texts = []
    for name, est in sorted(result.emitters.items()):
        if est.status == "ok" and est.base_p_emitter_m is not None:
            x, y = float(est.base_p_emitter_m[0]), float(est.base_p_emitter_m[1])
            ax.plot(x, y, "x", color=_EST, ms=9, mew=2, zorder=4,
                    label="emitter estimate (2σ ellipse)" if first_est else None)  # fmt: skip
            first_est = False
            if est.covariance_m2 is not None:
                w, h, a = ellipse_xy(est.covariance_m2)
                ax.add_patch(
                    Ellipse(
                        (x, y), w, h, angle=a, fill=False, color=_EST, lw=1.2, alpha=0.8, zorder=5
                    )  # fmt: skip
                )
            if labels:
                texts.append(
                    ax.annotate(
                        _emitter_label(name, est.covariance_m2),
                        (x, y),
                        textcoords="offset points",
                        xytext=(6, 6),
                        color=_EST,
                    )  # fmt: skip
                )
        if name in truth_emitters:
            tx, ty = float(truth_emitters[name][0]), float(truth_emitters[name][1])
            ax.plot(tx, ty, "*", color="black", ms=11, mfc="none", zorder=3,
                    label="emitter truth" if first_truth else None)  # fmt: skip
            first_truth = False
            if est.status != "ok" and labels:
                texts.append(ax.annotate(f"{name} (unobservable)", (tx, ty),
                                         textcoords="offset points", xytext=(6, -12),
                                         color="gray"))  # fmt: skip
    for name, p in sorted(truth_emitters.items()):  # truth of emitters the result lacks
        if name not in result.emitters:
            ax.plot(p[0], p[1], "*", color="black", ms=11, mfc="none",
                    label="emitter truth" if first_truth else None)  # fmt: skip
            first_truth = False
    return texts


def _keep_labels_inside(ax: Axes, texts: list) -> None:
    """Labels right of centre are written leftwards of their point, labels near the top
    below it: a label never runs over the axes' border."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    for t in texts:
        x, y = t.xy
        dx, dy = t.xyann
        if x > x0 + 0.6 * (x1 - x0):
            t.set_horizontalalignment("right")
            dx = -abs(dx)
        if y > y0 + 0.9 * (y1 - y0):
            dy = -abs(dy) - 6
        t.xyann = (dx, dy)


def _draw_home(ax: Axes, result: Result, colours: dict[str, tuple[float, ...]]) -> bool:
    """The way home of each drone from its last pose: an arrow to the base and the 2-sigma
    ellipse of where home is seen from the drone (at the arrow's head)."""
    from rfgraph.estimation.home import home_at

    drawn = False
    for drone, traj in sorted(result.drones.items()):
        if traj.status != "ok" or not len(traj.base_p_body_m):
            continue
        p = np.asarray(traj.base_p_body_m[-1], dtype=float)
        h = home_at(p, traj.base_q_body_xyzw[-1], traj.final_covariance)
        ax.annotate("", (0.0, 0.0), (p[0], p[1]), zorder=2,
                    arrowprops={"arrowstyle": "-|>", "color": colours[drone], "lw": 1.2,
                                "ls": (0, (4, 2)), "shrinkA": 0, "shrinkB": 0})  # fmt: skip
        sigma = f" ± {h.sigma_distance_m:.2g}" if np.isfinite(h.sigma_distance_m) else ""
        # at the drone's end, away from the base, where the arrows of the team meet
        away = p[:2] / max(float(np.linalg.norm(p[:2])), 1e-9)
        ax.annotate(f"{drone} home {h.distance_m:.0f}{sigma} m", (p[0], p[1]), color=colours[drone],
                    fontsize="small", ha="left" if away[0] >= 0 else "right",
                    va="bottom" if away[1] >= 0 else "top", textcoords="offset points",
                    xytext=(8 * away[0], 8 * away[1]), zorder=6)  # fmt: skip
        if np.isfinite(h.covariance_m2).all():
            w, hh, a = ellipse_xy(h.covariance_m2)
            ax.add_patch(Ellipse((0.0, 0.0), w, hh, angle=a, fill=False, color=colours[drone],
                                 lw=1.0, alpha=0.8))  # fmt: skip
        drawn = True
    if drawn:  # one legend entry for every arrow
        ax.plot([], [], "--", color="gray", lw=1.2, label="way home from the last pose (2σ)")
    return drawn


ZOOM_BELOW = 0.03
"""An emitter whose 2-sigma ellipse is smaller than this fraction of the map's span gets a
zoom panel (at the ~1 km scale of a flight, a few-metre ellipse hides under its marker)."""

MAX_ZOOMS = 6


def _zoom_candidates(result: Result, span_m: float) -> list[str]:
    names = []
    for name, est in sorted(result.emitters.items()):
        if est.status != "ok" or est.base_p_emitter_m is None or est.covariance_m2 is None:
            continue
        w, h, _ = ellipse_xy(est.covariance_m2)
        if max(w, h) < ZOOM_BELOW * span_m:
            names.append(name)
    return names[:MAX_ZOOMS]


def _draw_zoom(ax: Axes, result: Result, truth_emitters: dict, name: str) -> None:
    est = result.emitters[name]
    if est.base_p_emitter_m is None or est.covariance_m2 is None:  # not a candidate
        return
    x, y = float(est.base_p_emitter_m[0]), float(est.base_p_emitter_m[1])
    w, h, _ = ellipse_xy(est.covariance_m2)
    half = 0.8 * max(w, h)
    if name in truth_emitters:
        t = np.asarray(truth_emitters[name], dtype=float)
        half = max(half, 1.3 * float(np.max(np.abs(t[:2] - [x, y]))))
    _draw_emitters(ax, result, truth_emitters, labels=False)
    ax.set_xlim(x - half, x + half)
    ax.set_ylim(y - half, y + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(_emitter_label(name, est.covariance_m2), fontsize="small", color=_EST)
    ax.tick_params(labelsize="x-small")
    ax.grid(True, alpha=0.3)


@_plain_text
def plot_top_view(
    result: Result, path: str | Path, *, truths: Iterable[Truth] | None = None
) -> Path:
    """Plot trajectories and emitters seen from above (x-y plane of the base frame).

    Each drone's estimated trajectory is a solid line (start marked with a circle); its truth,
    when given, the same colour dashed; a dashed arrow from its last pose to the base is its
    way home, labelled with the distance ± sigma, with the 2-sigma ellipse of where home is
    seen from the drone around the base. Emitter estimates are crosses with the 2-sigma
    ellipse of the x-y block of their covariance (to scale) and a label with their
    ``σ3d`` = sqrt(trace P) (the terminal's ``sigma3d_m``); truths are hollow stars. The
    base (origin) is a black triangle. Axes are equal. Emitters whose ellipse is too small
    to see on the map get a zoom panel each below it (:data:`ZOOM_BELOW`).

    Args:
        result: the estimate.
        path: PNG file to write.
        truths: optional ground truth.

    Returns:
        The path written.
    """
    truth_drones, truth_emitters = truth_tracks(truths or [])
    fig = plt.figure(figsize=(10, 7))
    ax = fig.add_axes((0.09, 0.08, 0.6, 0.86))
    colours = drone_colours(set(result.drones) | set(truth_drones))
    for drone, colour in colours.items():
        traj = result.drones.get(drone)
        if traj is not None and traj.status == "ok" and len(traj.stamps_s):
            p = np.asarray(traj.base_p_body_m, dtype=float)
            ax.plot(p[:, 0], p[:, 1], "-", color=colour, lw=1.5, label=f"{drone} estimate")
            ax.plot(p[0, 0], p[0, 1], "o", color=colour, ms=5)
        if drone in truth_drones:
            tp = truth_drones[drone][1]
            note = " (estimate unobservable)" if traj is not None and traj.status != "ok" else ""
            ax.plot(tp[:, 0], tp[:, 1], "--", color=colour, lw=1.0, alpha=0.8,
                    label=f"{drone} truth{note}")  # fmt: skip
    texts = _draw_emitters(ax, result, truth_emitters)
    _draw_home(ax, result, colours)
    ax.plot(0.0, 0.0, "^", color="black", ms=10, label="base (origin)", zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m] (base frame)")
    ax.set_ylabel("y [m] (base frame)")
    ax.set_title("Top view: trajectories, emitters and the way home")
    ax.margins(0.08)
    legend = ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0
    )
    # The layout from the legend's width alone: tight_layout measures every tick label and
    # was a third of this plot's time, waited for at the end of every solve.
    canvas = cast("FigureCanvasAgg", fig.canvas)  # the Agg backend, chosen above
    width = legend.get_window_extent(canvas.get_renderer()).width / fig.bbox.width
    right = max(0.5, 0.98 - width - 0.01)
    ax.apply_aspect()
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    zooms = _zoom_candidates(result, max(x1 - x0, y1 - y0))
    if zooms:
        fig.set_size_inches(10, 9.5)
        bottom = 0.30
        n = len(zooms)
        size = min(0.2, (right - 0.09 - 0.04 * (n - 1)) / n)
        for i, name in enumerate(zooms):
            zax = fig.add_axes((0.09 + i * (size + 0.04), 0.04, size, 0.2))
            _draw_zoom(zax, result, truth_emitters, name)
        ax.set_position((0.09, bottom, right - 0.09, 0.94 - bottom))
    else:
        ax.set_position((0.09, 0.08, right - 0.09, 0.86))
    ax.apply_aspect()
    _keep_labels_inside(ax, texts)
    return _save(fig, path, layout=False)


def _save(fig: plt.Figure, path: str | Path, *, layout: bool = True) -> Path:
    path = Path(path)
    if layout:
        fig.tight_layout()
    # zlib level 1: faster writes for slightly larger files (plots are mostly flat colour,
    # which compresses well at any level; the figures: docs/decisions.md)
    fig.savefig(path, dpi=_DPI, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path


def _plot_drone_errors(ax: Axes, result: Result, truth_drones: dict) -> None:
    t0 = _t0(result)
    plotted = False
    colours = drone_colours(set(result.drones) | set(truth_drones))
    with_sigma = False
    for drone, traj in sorted(result.drones.items()):
        if traj.status != "ok" or drone not in truth_drones or len(traj.stamps_s) == 0:
            continue
        errors = position_errors_m(traj.stamps_s, traj.base_p_body_m, *truth_drones[drone])
        t = np.asarray(traj.stamps_s, dtype=float) - t0
        ax.plot(t, errors, lw=1.2, color=colours[drone], label=drone)
        if traj.position_sigma_m is not None:
            expected = np.linalg.norm(np.asarray(traj.position_sigma_m, dtype=float), axis=1)
            ax.plot(t, expected, ":", lw=1.5, color=colours[drone])
            with_sigma = True
        plotted = True
    if not plotted:
        ax.text(0.5, 0.5, "no drone with both estimate and truth", ha="center",
                transform=ax.transAxes)  # fmt: skip
    else:
        if with_sigma:  # one entry for every dotted line: the legend stays one per drone
            ax.plot([], [], ":", color="gray", lw=1.5, label="σ3d = sqrt(tr P), expected error")
        n = len(ax.get_legend_handles_labels()[0])
        if n > 7:  # outside, beside the axes, instead of over the curves
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
                      ncol=1 + n // 25, borderaxespad=0.0)  # fmt: skip
        else:
            ax.legend(loc="best", fontsize="small")
    ax.set_xlabel(f"time since first stamp [s] (t0 = {t0:.3f} s)")
    ax.set_ylabel("position error [m]")
    ax.set_title("Drone position error vs truth")
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)


def _plot_emitter_errors(ax: Axes, result: Result, truth_emitters: dict) -> None:
    errors = emitter_errors_m(result, truth_emitters)
    names = sorted(errors)
    unobservable = sorted(n for n, e in result.emitters.items() if e.status != "ok")
    if not names:
        ax.text(0.5, 0.6, "no emitter with both estimate and truth", ha="center",
                transform=ax.transAxes)  # fmt: skip
    if names:
        x = np.arange(len(names))
        bars = ax.bar(x, [errors[n] for n in names], width=0.5, color="tab:red", alpha=0.7,
                      label="error")  # fmt: skip
        expected = [sigma3d_m(result.emitters[n].covariance_m2) for n in names]
        ax.plot(x, expected, "_", color="black", ms=30, mew=2)
        # the legend's own handle: a 30-point tick marker would stick out of the legend box
        ax.plot([], [], "-", color="black", lw=2, label="σ3d = sqrt(tr P), expected error")
        if len(names) <= 12:  # beyond, the numbers overlap: the axis tells the height
            ax.bar_label(bars, fmt="%.2f m", fontsize="small")
        ax.legend(loc="upper right", fontsize="small")
        top = np.nanmax([*[errors[n] for n in names], *expected, 0.0])
        ax.set_ylim(0.0, 1.3 * top if top > 0 else 1.0)
    for i in range(len(unobservable)):
        ax.text(len(names) + i, 0.0, "unobservable", ha="center", va="bottom", color="gray",
                fontsize="small", rotation=90)  # fmt: skip
    ticks = [*names, *unobservable]
    ax.set_xticks(range(len(ticks)), ticks, rotation=90 if len(ticks) > 12 else 0)
    ax.set_xlim(-0.6, max(len(names) + len(unobservable), 1) - 0.4)
    ax.set_xlabel("emitter")
    ax.set_ylabel("position error [m]")
    ax.set_title("Emitter position error vs truth")
    ax.grid(True, axis="y", alpha=0.3)


@_plain_text
def plot_errors_over_time(result: Result, truths: Iterable[Truth], path: str | Path) -> Path:
    """Plot each drone's position error over time and each emitter's final error.

    Top: Euclidean error of every drone with status ok against its interpolated truth, with
    the error a consistent estimate has on average, σ3d = sqrt(trace P) of the marginal
    covariance (from the per-axis sigmas), when the trajectory has sigmas. Below: a bar per
    emitter with status ok (error, m) with its σ3d; unobservable emitters named. With
    receiver clocks (log format v1.1), a third panel: each clock's offset over time
    (:func:`rfgraph.outputs.clock_plot.plot_clock_offsets`).

    Args:
        result: the estimate.
        truths: ground truth records.
        path: PNG file to write.

    Returns:
        The path written.
    """
    truths = list(truths)
    truth_drones, truth_emitters = truth_tracks(truths)
    if result.clocks:  # a v1 result keeps its two panels, pixel for pixel
        fig, (ax_drones, ax_emitters, ax_clocks) = plt.subplots(
            3, 1, figsize=(9, 10), gridspec_kw={"height_ratios": [3, 2, 3]}
        )
        colours = drone_colours(set(result.drones) | set(truth_drones) | set(result.clocks))
        plot_clock_offsets(ax_clocks, result, truths, _t0(result), colours)
    else:
        fig, (ax_drones, ax_emitters) = plt.subplots(
            2, 1, figsize=(9, 7), gridspec_kw={"height_ratios": [3, 2]}
        )
    _plot_drone_errors(ax_drones, result, truth_drones)
    _plot_emitter_errors(ax_emitters, result, truth_emitters)
    return _save(fig, path)
