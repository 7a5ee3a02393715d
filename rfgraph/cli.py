"""The ``rfgraph`` command: a thin layer that parses, calls the library, prints.

Every :class:`~rfgraph.errors.RfgraphError` becomes one line on stderr and exit code 1;
anything else is a bug and keeps its traceback. Ctrl-C is ``rfgraph: interrupted`` and exit
code 130 (also when it lands inside an extension module's import, which turns it into an
ImportError); a second Ctrl-C while the first one is being handled ends the process at once
(the output worker dies with it; the next solve removes what it left). Standard output
closed early (``| head``) ends the command quietly with exit code 141, as SIGPIPE would;
standard output that cannot be written (``> /dev/full``) is one error line and exit code 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from rfgraph.errors import ConfigError, OutputError, RfgraphError
from rfgraph.progress import Progress, group_warnings, nees_warning

if TYPE_CHECKING:  # pragma: no cover  (the CLI imports the library lazily: a fast --help)
    from rfgraph.config import RobustKernel, SmootherParams

EXIT_INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT)."""

EXIT_BROKEN_PIPE = 141
"""Exit code when standard output was closed early (128 + SIGPIPE)."""


class _StdoutClosed(Exception):
    """Standard output was closed by its reader (``rfgraph inspect --json f | head``)."""


class _StdoutUnwritable(OutputError):
    """Standard output cannot be written (``rfgraph inspect f > /dev/full``)."""


def _emit(text: str) -> None:
    """Print ``text`` on standard output and flush it, so that a failed write is raised
    here, where it is mapped, and not at interpreter exit as an ignored traceback."""
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        raise _StdoutClosed from None
    except OSError as exc:
        raise _StdoutUnwritable(f"cannot write to standard output: {exc.strerror or exc}") from None


def _load_params(path: str | None, robust: str | None) -> SmootherParams:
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
            params, robust=dataclasses.replace(params.robust, kernel=cast("RobustKernel", robust))
        )
    return params


MAX_SIMULATED_MESSAGES = 2_000_000
"""``rfgraph simulate`` refuses a scenario expected to make more messages than this (about a
minute of simulating; the message count grows with the square of the team, through the
peer ranges)."""


def cmd_simulate(args: argparse.Namespace) -> int:
    from rfgraph.datasets import preset, write_scenario_log
    from rfgraph.datasets.presets import expected_messages
    from rfgraph.outputs.files import prepare_output_file

    path = prepare_output_file(args.output)  # a bad -o now, not after simulating
    overrides: dict[str, Any] = {}
    for name in ("seed", "duration", "drones", "emitters", "tdoa_sigma_ns", "outlier_fraction"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    if args.clock != "none":
        from rfgraph.datasets.clocks import clock_class

        overrides["clock"] = clock_class(args.clock)
    if args.fdoa or args.cw_emitters is not None:  # log format v1.2
        overrides["sensors__fdoa"] = True
    if args.cw_emitters is not None:
        overrides["emitters__continuous_wave"] = args.cw_emitters
    if args.fdoa_sigma_hz is not None:
        overrides["noise__fdoa_sigma_hz"] = args.fdoa_sigma_hz
    scenario = preset(args.preset, **overrides)
    n = expected_messages(scenario)
    if n > MAX_SIMULATED_MESSAGES:
        raise ConfigError(
            f"this scenario would make about {n:.3g} messages, more than the "
            f"{MAX_SIMULATED_MESSAGES:.3g} rfgraph simulate writes: fewer drones, emitters "
            "or a shorter --duration"
        )
    try:
        with Progress("simulate") as progress:  # drawn only on a terminal
            write_scenario_log(scenario, path, progress)
    except OSError as exc:  # the disk filled, the directory went away meanwhile
        raise OutputError(f"cannot write {exc.filename or path}: {exc.strerror or exc}") from None
    _emit(f"wrote {path}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from rfgraph.io import open_log

    log = open_log(args.log)
    summary = log.summary().to_dict()
    if args.json:
        _emit(json.dumps(summary, indent=2))
        return 0
    lines = [f"{args.log}"]
    span = (summary["end"] or 0.0) - (summary["start"] or 0.0)
    if summary["start"] is not None:
        lines.append(f"  stamps   {summary['start']:.3f} .. {summary['end']:.3f} s ({span:.1f} s)")
    lines.append(f"  drones   {', '.join(summary['drones']) or '-'}")
    lines.append(f"  emitters {', '.join(summary['emitters']) or '-'}")
    for name, n in sorted(summary["counts"].items()):
        lines.append(f"  {n:>9}  {name}")
    for line in _warning_lines(log):
        lines.append(f"  warning: {line}")
    _emit("\n".join(lines))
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


def _solve_to(
    log_path: Path, outdir: Path, params, online: bool, live: tuple[str, int, float] | None = None
) -> dict:
    """``live``: (host, port, speed) of a live stream of the online replay."""
    from rfgraph.outputs.worker import OutputWorker

    with OutputWorker.start() as worker, contextlib.ExitStack() as stack:  # forked first
        from rfgraph.io import open_log
        from rfgraph.pipeline import solve_log

        with Progress("reading") as reading:
            log = open_log(
                log_path,
                progress=reading.messages if reading.enabled else None,
                ros=params.ros,
            )
        for line in _warning_lines(log, MAX_WARNING_CLASSES):  # a cut log says so at once
            print(f"rfgraph: warning: {line}", file=sys.stderr)
        stream = None
        if live is not None:  # after the fork (the server runs threads), knowing the drones
            from rfgraph.live import LiveStream

            drones = log.summary().drones
            stream = stack.enter_context(LiveStream(live[0], live[1], drones=drones))
            print(
                f"rfgraph: live on ws://{live[0]}:{stream.port} (Foxglove: open connection)",
                file=sys.stderr,
            )
        start, end = log.summary().start, log.summary().end
        span = (end - start) if start is not None and end is not None else None
        progress = stack.enter_context(Progress("online" if online else "batch", span_s=span))
        out = solve_log(
            log,
            outdir,
            params,
            online=online,
            progress=progress,
            worker=worker,
            live=stream,
            speed=live[2] if live is not None else 1.0,
        )
    solve = [*out["result"].warnings, nees_warning(out.get("evaluation"))]
    for line in group_warnings([w for w in solve if w], MAX_WARNING_CLASSES):
        print(f"rfgraph: warning: {line}", file=sys.stderr)
    for line in out["warnings"]:  # outputs that could not be written
        print(f"rfgraph: warning: {line}", file=sys.stderr)
    return out


def cmd_solve(args: argparse.Namespace) -> int:
    if not args.output:  # Path("") is the current directory
        raise OutputError("output directory is an empty string: name a directory")
    if args.live and not args.online:
        raise ConfigError("--live streams the online estimator: add --online")
    if not (args.speed >= 0.0 and math.isfinite(args.speed)):
        raise ConfigError(f"--speed must be a finite number >= 0, not {args.speed}")
    params = _calibrating(_load_params(args.config, args.robust), args)
    noise_path = _noise_path(args)
    live = (args.host, args.port, args.speed) if args.live else None
    out = _solve_to(Path(args.log), Path(args.output), params, args.online, live)
    names = ", ".join(sorted(p.name for p in out["paths"].values()))
    _emit(f"{out['table']}\noutputs in {args.output}/: {names}")
    calibration = out.get("calibration")
    if calibration is not None:
        from rfgraph.outputs.report import calibration_lines

        _emit("\n".join(calibration_lines(calibration)))
        if noise_path is not None:
            _write_noise(noise_path, calibration)
    return 0


def _calibrating(params: SmootherParams, args: argparse.Namespace) -> SmootherParams:
    """``--calibrate`` switches ``[calibrate] enabled`` on (batch only)."""
    if not getattr(args, "calibrate", False):
        if getattr(args, "write_noise", None):
            raise ConfigError("--write-noise writes the scales --calibrate estimates: add it")
        return params
    if args.online:
        raise ConfigError(
            "--calibrate runs in the batch smoother: solve without --online, write the scales "
            "with --write-noise noise.toml, then --online --config noise.toml"
        )
    import dataclasses

    return dataclasses.replace(
        params, calibrate=dataclasses.replace(params.calibrate, enabled=True)
    )


def _noise_path(args: argparse.Namespace) -> Path | None:
    """The ``--write-noise`` file, checked before the solve (a bad path fails now)."""
    if not getattr(args, "write_noise", None):
        return None
    from rfgraph.outputs.files import prepare_output_file

    return prepare_output_file(args.write_noise)


def _write_noise(path: Path, calibration: dict[str, Any]) -> None:
    from rfgraph.estimation.calibration.solve import noise_toml

    try:
        path.write_text(noise_toml(calibration.get("scales", {})))
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    _emit(f"noise scales written to {path} (use: --config {path})")


def cmd_solve_logs(args: argparse.Namespace) -> int:
    """``rfgraph solve``: one log file as :func:`cmd_solve`; several, a directory, a glob
    pattern or ``--scheduler`` as a fleet (:func:`cmd_solve_fleet`)."""
    from rfgraph.fleet.logs import is_fleet

    if args.scheduler is None and not is_fleet(args.logs):
        return cmd_solve(argparse.Namespace(**vars(args), log=args.logs[0]))
    return cmd_solve_fleet(args)


def _fleet_progress(row: Any, done: int, total: int, t0: float) -> None:
    """A failed log's line, always; the progress across logs when stderr is a terminal."""
    tty = sys.stderr.isatty()
    clear = "\r\033[K" if tty else ""
    if row.status != "ok":
        where = "" if row.log in row.error else f"{row.log}: "  # the reader's names it
        sys.stderr.write(f"{clear}rfgraph: warning: {where}{row.error}\n")
    if tty:
        elapsed = time.perf_counter() - t0
        eta = elapsed / done * (total - done)
        sys.stderr.write(
            f"\rrfgraph: [{done}/{total} logs] {elapsed:6.1f} s, ETA {eta:6.1f} s"
            + ("\n" if done == total else "")
        )
    sys.stderr.flush()


def cmd_solve_fleet(args: argparse.Namespace) -> int:
    """Several logs: one sub-directory of outputs per log, fleet.csv and fleet.json."""
    from rfgraph.errors import FleetError

    if getattr(args, "live", False):
        raise ConfigError("--live streams one log: give a single log file, without --scheduler")
    from rfgraph.fleet.executor import scheduler_from_env
    from rfgraph.fleet.runner import solve_fleet
    from rfgraph.fleet.table import fleet_table

    if getattr(args, "write_noise", None):
        raise ConfigError("--write-noise writes one log's scales: give a single log file")
    params = _calibrating(_load_params(args.config, args.robust), args)
    scheduler = args.scheduler or scheduler_from_env()
    t0 = time.perf_counter()
    run = solve_fleet(
        args.logs,
        Path(args.output),
        params,
        online=args.online,
        workers=args.workers,
        scheduler=scheduler,
        on_row=lambda row, done, total: _fleet_progress(row, done, total, t0),
    )
    print(fleet_table(run.rows))
    ok = len(run.rows) - len(run.errors)
    print(
        f"{ok} of {len(run.rows)} logs solved in {run.wall_s:.1f} s; outputs in {args.output}/: "
        "fleet.csv, fleet.json and one sub-directory per log"
    )
    if run.errors:
        raise FleetError(f"{len(run.errors)} of {len(run.rows)} logs failed (see fleet.csv)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from rfgraph.datasets import preset, write_scenario_log
    from rfgraph.outputs.files import prepare_outdir

    outdir = prepare_outdir(args.output)  # the simulated log goes in it too
    log_path = outdir / "demo_flight.mcap"
    t0 = time.perf_counter()
    scenario = preset("default", seed=args.seed)
    try:
        write_scenario_log(scenario, log_path)
    except OSError as exc:
        raise OutputError(f"cannot write {log_path}: {exc.strerror or exc}") from None
    _emit(f"simulated the default scenario (seed {args.seed}) -> {log_path}")
    out = _solve_to(log_path, outdir, _load_params(None, None), online=False)
    _emit(
        f"{out['table']}\ntotal {time.perf_counter() - t0:.1f} s; outputs in {outdir}/ "
        "(report.json, trajectories.csv, emitters.csv, estimate.mcap for Foxglove, PNG plots)"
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

    s = sub.add_parser(
        "simulate",
        help="simulate a flight and write a v1 MCAP log",
        description="Simulate a flight and write a v1 MCAP log. Sizes are bounded: at most "
        f"1000 drones, and about {MAX_SIMULATED_MESSAGES:,} messages (the team's peer "
        "ranges grow with the square of its size).",
    )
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
    s.add_argument(
        "--fdoa",
        action="store_true",
        help="FDOA (Doppler, log format v1.2) for every emission, velocity in the odometry",
    )
    s.add_argument(
        "--cw-emitters",
        type=int,
        help="the last N emitters are continuous carriers: FDOA only, no TDOA (implies --fdoa)",
    )
    s.add_argument("--fdoa-sigma-hz", type=float, help="FDOA noise sigma, Hz (default 0.1)")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("inspect", help="summarise a flight log")
    s.add_argument("log")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_inspect)

    s = sub.add_parser(
        "solve",
        help="smooth a flight log (batch, or --online replay), or a fleet of logs",
        description="Smooth a flight log. Several logs, a directory of .mcap logs or a glob "
        "pattern are a fleet: one sub-directory of outputs per log plus fleet.csv and "
        "fleet.json, solved on local worker processes or, with --scheduler, a Dask cluster.",
    )
    s.add_argument("logs", nargs="+", metavar="LOG", help="log file(s), directory or pattern")
    s.add_argument("-o", "--output", required=True, help="output directory")
    s.add_argument("--config", help="TOML file of parameters (see README)")
    s.add_argument(
        "--robust",
        choices=["huber", "cauchy", "tukey", "none"],
        help="robust kernel on TDOA and ranges (overrides the config; default huber)",
    )
    s.add_argument("--online", action="store_true", help="replay through the iSAM2 estimator")
    s.add_argument(
        "--calibrate",
        action="store_true",
        help="estimate a sigma scale per measurement group from the log (batch; [calibrate])",
    )
    s.add_argument(
        "--write-noise",
        metavar="TOML",
        help="with --calibrate: write the scales to this file, read back with --config",
    )
    s.add_argument(
        "--workers", type=int, help="fleet: local worker processes (default: one per core)"
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="fleet: run on the Dask scheduler at tcp://HOST:PORT (default: "
        "$DASK_SCHEDULER_ADDRESS, else local workers); logs must be readable by its workers",
    )
    s.add_argument(
        "--live",
        action="store_true",
        help="with --online: stream every update to Foxglove over WebSocket (see docs/live.md)",
    )
    s.add_argument("--host", default="127.0.0.1", help="--live: interface (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=8765, help="--live: port (default 8765; 0: any)")
    s.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="--live: replay at this many times real time (default 1; 0: as fast as it goes)",
    )
    s.set_defaults(func=cmd_solve_logs)

    s = sub.add_parser("demo", help="simulate the default flight, solve it, show the result")
    s.add_argument("-o", "--output", default="rfgraph-demo", help="output directory")
    s.add_argument("--seed", type=int, default=1)
    s.set_defaults(func=cmd_demo)
    return ap


def _interrupted_import(exc: ImportError) -> bool:
    """Whether ``exc`` is a Ctrl-C inside an extension module's initialisation (pybind11
    reports it as ``ImportError: initialization failed`` caused by the KeyboardInterrupt)."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


@contextmanager
def _interrupt_handling() -> Iterator[Callable[[], None]]:
    """Ctrl-C raises KeyboardInterrupt once; a second one while the first is handled ends
    the process at once (cleanup that waits, e.g. on the output worker, must not turn it
    into a traceback). Yields the function that reports the interruption (once)."""
    reported = False

    def report() -> None:
        nonlocal reported
        if not reported:
            reported = True
            print("rfgraph: interrupted", file=sys.stderr, flush=True)

    count = 0

    def on_sigint(signum: int, frame: Any) -> None:
        nonlocal count
        count += 1
        if count > 1:
            report()
            os._exit(EXIT_INTERRUPTED)
        raise KeyboardInterrupt

    install = (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    previous = signal.signal(signal.SIGINT, on_sigint) if install else None
    try:
        yield report
    finally:
        if install and count == 0:  # once interrupted, a later Ctrl-C (on the way out,
            signal.signal(signal.SIGINT, previous)  # after main returns) must not be a traceback


def _silence_stdout() -> None:
    """Point standard output at the null device, so that the interpreter's last flush of
    what could not be written is not an ignored-exception traceback."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError, AttributeError):  # no real stdout (embedded, pytest)
        pass


def main(argv: list[str] | None = None) -> int:
    with _interrupt_handling() as report_interrupt:
        try:
            args = build_parser().parse_args(argv)
            return int(args.func(args))
        except RfgraphError as exc:
            if isinstance(exc, _StdoutUnwritable):
                _silence_stdout()
            print(f"rfgraph: error: {exc}", file=sys.stderr)
            return 1
        except _StdoutClosed:
            _silence_stdout()
            return EXIT_BROKEN_PIPE
        except KeyboardInterrupt:
            report_interrupt()
            return EXIT_INTERRUPTED
        except ImportError as exc:
            if not _interrupted_import(exc):
                raise
            report_interrupt()
            return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
