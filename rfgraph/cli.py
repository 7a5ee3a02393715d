"""The ``rfgraph`` command: a thin layer that parses, calls the library, prints.

Every :class:`~rfgraph.errors.RfgraphError` becomes one line on stderr and exit code 1;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from rfgraph.errors import ConfigError, RfgraphError


class _Progress:
    """A one-line progress display on stderr (only when stderr is a terminal)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.perf_counter()
        if not self.enabled or (now - self._last < 0.2 and fraction < 1.0):
            return
        self._last = now
        bar = "#" * int(30 * min(max(fraction, 0.0), 1.0))
        sys.stderr.write(
            f"\r{self.label}: {stage:<10} [{bar:<30}] {100 * fraction:5.1f}% {now - self.t0:6.1f} s"
        )
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def messages(self, done: int, total: int | None) -> None:
        self("reading", done / total if total else 0.0)


def _load_params(path: str | None, robust: str | None):
    from rfgraph.config import SmootherParams, params_from_dict

    params = SmootherParams()
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {path}") from None
        except IsADirectoryError:
            raise ConfigError(f"config file {path} is a directory") from None
        except OSError as exc:  # no permission, an I/O error
            raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: not valid TOML ({exc})") from None
        params = params_from_dict(SmootherParams, data, where=path)
    if robust is not None:
        import dataclasses

        params = dataclasses.replace(
            params, robust=dataclasses.replace(params.robust, kernel=robust)
        )
    return params


def cmd_simulate(args: argparse.Namespace) -> int:
    from rfgraph.datasets import preset, write_scenario_log

    overrides: dict[str, Any] = {}
    for name in ("seed", "duration", "drones", "emitters", "tdoa_sigma_ns", "outlier_fraction"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    if args.clock != "none":
        from rfgraph.datasets.clocks import clock_class

        overrides["clock"] = clock_class(args.clock)
    scenario = preset(args.preset, **overrides)
    path = write_scenario_log(scenario, Path(args.output))
    print(f"wrote {path}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from rfgraph.io import open_log

    log = open_log(args.log)
    summary = log.summary().to_dict()
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.log}")
    span = (summary["end"] or 0.0) - (summary["start"] or 0.0)
    if summary["start"] is not None:
        print(f"  stamps   {summary['start']:.3f} .. {summary['end']:.3f} s ({span:.1f} s)")
    print(f"  drones   {', '.join(summary['drones']) or '-'}")
    print(f"  emitters {', '.join(summary['emitters']) or '-'}")
    for name, n in sorted(summary["counts"].items()):
        print(f"  {n:>9}  {name}")
    for line in _warning_lines(log):
        print(f"  warning: {line}")
    return 0


MAX_WARNING_CLASSES = 10
"""Warning classes ``rfgraph solve`` prints on stderr; the rest are counted in one line."""


def _warning_lines(log: Any, limit: int | None = None) -> list[str]:
    """One line per class of reader warning, with its count (``truncated`` in full)."""
    lines = []
    for reason, n in log.summary().warnings.items():
        detail = next((w for w in log.warnings if w.startswith(reason + ":")), None)
        line = detail if reason == "truncated" and detail else reason
        lines.append(line + (f" (x{n})" if n > 1 else ""))
    if limit is not None and len(lines) > limit:
        rest = len(lines) - limit
        lines = [*lines[:limit], f"{rest} more kinds of warning (all in report.json)"]
    return lines


def _solve_to(log_path: Path, outdir: Path, params, online: bool) -> dict:
    from rfgraph.outputs.worker import OutputWorker

    with OutputWorker.start() as worker:  # first: forked before GTSAM is imported
        from rfgraph.io import open_log
        from rfgraph.pipeline import solve_log

        progress = _Progress("rfgraph")
        log = open_log(log_path, progress=progress.messages if progress.enabled else None)
        for line in _warning_lines(log, MAX_WARNING_CLASSES):  # a cut log says so at once
            print(f"rfgraph: warning: {line}", file=sys.stderr)
        out = solve_log(log, outdir, params, online=online, progress=progress, worker=worker)
    for line in out["warnings"]:
        print(f"rfgraph: warning: {line}", file=sys.stderr)
    return out


def cmd_solve(args: argparse.Namespace) -> int:
    from rfgraph.outputs.files import prepare_outdir  # light: the output worker forks later

    params = _load_params(args.config, args.robust)
    prepare_outdir(args.output)  # a bad -o now, not after the solve
    out = _solve_to(Path(args.log), Path(args.output), params, args.online)
    print(out["table"])
    print(f"outputs in {args.output}/: " + ", ".join(sorted(p.name for p in out["paths"].values())))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from rfgraph.datasets import preset, write_scenario_log
    from rfgraph.outputs.files import prepare_outdir

    outdir = prepare_outdir(args.output)
    log_path = outdir / "demo_flight.mcap"
    t0 = time.perf_counter()
    scenario = preset("default", seed=args.seed)
    write_scenario_log(scenario, log_path)
    print(f"simulated the default scenario (seed {args.seed}) -> {log_path}")
    out = _solve_to(log_path, outdir, _load_params(None, None), online=False)
    print(out["table"])
    print(
        f"total {time.perf_counter() - t0:.1f} s; outputs in {outdir}/ (report.json, "
        "trajectories.csv, emitters.csv, estimate.mcap for Foxglove, PNG plots)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    from rfgraph import __version__

    ap = argparse.ArgumentParser(
        prog="rfgraph",
        description="Drone trajectories and unknown RF emitters, jointly, from a flight log of "
        "TDOA, ranges, odometry and altitude (GTSAM factor graphs).",
        epilog="Start with `rfgraph demo`; `rfgraph solve LOG -o OUT` for a log of yours.",
    )
    ap.add_argument("--version", action="version", version=f"rfgraph {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a flight and write a v1 MCAP log")
    s.add_argument("-o", "--output", required=True, help="output log (.mcap)")
    s.add_argument("--preset", default="default", help="scenario preset (default: default)")
    s.add_argument("--seed", type=int)
    s.add_argument("--duration", type=float, help="flight duration, s")
    s.add_argument("--drones", type=int, help="number of drones")
    s.add_argument("--emitters", type=int, help="number of emitters")
    s.add_argument("--tdoa-sigma-ns", type=float, help="TDOA noise sigma, ns")
    s.add_argument("--outlier-fraction", type=float, help="fraction of late (multipath) TDOA")
    s.add_argument(
        "--clock",
        choices=["none", "tcxo", "ocxo"],
        default="none",
        help="receivers on their own clocks (log format v1.1), of this oscillator class "
        "(default none: one shared clock)",
    )
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("inspect", help="summarise a flight log")
    s.add_argument("log")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_inspect)

    s = sub.add_parser("solve", help="smooth a flight log (batch, or --online replay)")
    s.add_argument("log")
    s.add_argument("-o", "--output", required=True, help="output directory")
    s.add_argument("--config", help="TOML file of parameters (see README)")
    s.add_argument(
        "--robust",
        choices=["huber", "cauchy", "tukey", "none"],
        help="robust kernel on TDOA and ranges (overrides the config; default huber)",
    )
    s.add_argument("--online", action="store_true", help="replay through the iSAM2 estimator")
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("demo", help="simulate the default flight, solve it, show the result")
    s.add_argument("-o", "--output", default="rfgraph-demo", help="output directory")
    s.add_argument("--seed", type=int, default=1)
    s.set_defaults(func=cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except RfgraphError as exc:
        print(f"rfgraph: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rfgraph: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
