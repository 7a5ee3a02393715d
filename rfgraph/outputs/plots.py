"""Figures of an estimate: a top view of the flight and the errors against truth over time.

Matplotlib with the non-interactive ``Agg`` backend (figures are written to files, nothing
is displayed). Positions are in the base frame, metres; times in seconds from the first
stamp of the flight.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import ParamSpec, TypeVar

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from rfgraph.evaluation.metrics import emitter_errors_m, position_errors_m, truth_tracks  # noqa: E402
from rfgraph.model import Truth  # noqa: E402
from rfgraph.results import Result  # noqa: E402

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


def _draw_emitters(ax: Axes, result: Result, truth_emitters: dict[str, np.ndarray]) -> None:
    first_est, first_truth = True, True
    for name, est in sorted(result.emitters.items()):
        if est.status == "ok" and est.base_p_emitter_m is not None:
            x, y = float(est.base_p_emitter_m[0]), float(est.base_p_emitter_m[1])
            ax.plot(x, y, "x", color="tab:red", ms=9, mew=2,
                    label="emitter estimate (2σ ellipse)" if first_est else None)  # fmt: skip
            first_est = False
            if est.covariance_m2 is not None:
                w, h, a = ellipse_xy(est.covariance_m2)
                ax.add_patch(
                    Ellipse((x, y), w, h, angle=a, fill=False, color="tab:red", lw=1.2, alpha=0.8)
                )
            sigma = est.sigma_m
            label = name if sigma is None else f"{name} (σ {np.sqrt(np.mean(sigma**2)):.2g} m)"
            ax.annotate(label, (x, y), textcoords="offset points", xytext=(6, 6), color="tab:red")
        if name in truth_emitters:
            tx, ty = float(truth_emitters[name][0]), float(truth_emitters[name][1])
            ax.plot(tx, ty, "*", color="black", ms=11, mfc="none",
                    label="emitter truth" if first_truth else None)  # fmt: skip
            first_truth = False
            if est.status != "ok":
                ax.annotate(f"{name} (unobservable)", (tx, ty), textcoords="offset points",
                            xytext=(6, -12), color="gray")  # fmt: skip
    for name, p in sorted(truth_emitters.items()):  # truth of emitters the result lacks
        if name not in result.emitters:
            ax.plot(p[0], p[1], "*", color="black", ms=11, mfc="none",
                    label="emitter truth" if first_truth else None)  # fmt: skip
            first_truth = False


@_plain_text
def plot_top_view(
    result: Result, path: str | Path, *, truths: Iterable[Truth] | None = None
) -> Path:
    """Plot trajectories and emitters seen from above (x-y plane of the base frame).

    Each drone's estimated trajectory is a solid line (start marked with a circle); its truth,
    when given, the same colour dashed. Emitter estimates are crosses with the 2-sigma ellipse
    of the x-y block of their covariance (to scale) and a label with their sigma (RMS of the
    per-axis sigmas, m); truths are hollow stars. The base (origin) is a
    black triangle. Axes are equal.

    Args:
        result: the estimate.
        path: PNG file to write.
        truths: optional ground truth.

    Returns:
        The path written.
    """
    truth_drones, truth_emitters = truth_tracks(truths or [])
    fig, ax = plt.subplots(figsize=(10, 7))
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
    _draw_emitters(ax, result, truth_emitters)
    ax.plot(0.0, 0.0, "^", color="black", ms=10, label="base (origin)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m] (base frame)")
    ax.set_ylabel("y [m] (base frame)")
    ax.set_title("Top view: trajectories and emitters")
    ax.margins(0.08)
    legend = ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0
    )
    # The layout from the legend's width alone: tight_layout measures every tick label and
    # was a third of this plot's time (~35 ms, waited for at the end of every solve).
    width = legend.get_window_extent(fig.canvas.get_renderer()).width / fig.bbox.width
    fig.subplots_adjust(left=0.09, right=max(0.5, 0.98 - width - 0.01), top=0.94, bottom=0.08)
    return _save(fig, path, layout=False)


def _save(fig: plt.Figure, path: str | Path, *, layout: bool = True) -> Path:
    path = Path(path)
    if layout:
        fig.tight_layout()
    # zlib level 1: a fifth of the write time less for a PNG ~1.3x larger (plots are mostly
    # flat colour, which compresses well at any level)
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
            ax.plot([], [], ":", color="gray", lw=1.5, label="expected error sqrt(tr P)")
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


def _expected_error_m(covariance_m2: np.ndarray | None) -> float:
    """sqrt(trace P): the RMS Euclidean error a consistent estimate has, metres."""
    if covariance_m2 is None:
        return float("nan")
    return float(np.sqrt(max(np.trace(np.asarray(covariance_m2, dtype=float)), 0.0)))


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
        expected = [_expected_error_m(result.emitters[n].covariance_m2) for n in names]
        ax.plot(x, expected, "_", color="black", ms=30, mew=2,
                label="expected error sqrt(tr P)")  # fmt: skip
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
    the error a consistent estimate has on average (sqrt of the trace of the marginal
    covariance, from the per-axis sigmas) when the trajectory has sigmas. Bottom: a bar per
    emitter with status ok (error, m) with its sqrt(trace P); unobservable emitters named.

    Args:
        result: the estimate.
        truths: ground truth records.
        path: PNG file to write.

    Returns:
        The path written.
    """
    truth_drones, truth_emitters = truth_tracks(truths)
    fig, (ax_drones, ax_emitters) = plt.subplots(
        2, 1, figsize=(9, 7), gridspec_kw={"height_ratios": [3, 2]}
    )
    _plot_drone_errors(ax_drones, result, truth_drones)
    _plot_emitter_errors(ax_emitters, result, truth_emitters)
    return _save(fig, path)
