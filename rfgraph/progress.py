"""What a person sees on stderr while rfgraph works: a progress bar and grouped warnings.

The bar (``rich``) is drawn only when stderr is a terminal, so logs and pipes get the
results and the warnings, never carriage returns. Long work reports through a plain
callback, ``progress(stage, fraction)`` (the batch smoother's horizons, the online replay),
or ``progress.messages(done, total)`` (the reader); the library never sees this class.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Iterable
from typing import IO, Any


class Progress:
    """A progress bar on stderr for one piece of work, in stages.

    Args:
        label: what is being done ("rfgraph", "simulate", ...).
        span_s: the duration of the log being replayed, seconds: the online stage then shows
            its real-time factor (log seconds per wall second).
        stream: where to draw (default stderr).
        enabled: draw at all (default: only when ``stream`` is a terminal).
    """

    def __init__(
        self,
        label: str,
        *,
        span_s: float | None = None,
        stream: IO[str] | None = None,
        enabled: bool | None = None,
    ) -> None:
        self.label = label
        self.span_s = span_s
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._bar: Any = None
        self._task: Any = None
        self._stage_start: dict[str, float] = {}

    def _start(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, TaskProgressColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as Bar

        self._bar = Bar(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TaskProgressColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[detail]}"),
            console=Console(file=self.stream),
            transient=False,
        )
        self._bar.start()
        self._task = self._bar.add_task(self.label, total=1.0, detail="")

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        if self._bar is None:
            self._start()
        now = time.perf_counter()
        t0 = self._stage_start.setdefault(stage, now)
        detail = stage
        if stage == "online" and self.span_s and now > t0 and fraction > 0:
            detail += f"  {fraction * self.span_s / (now - t0):.1f}x real time"
        self._bar.update(
            self._task,
            completed=min(max(fraction, 0.0), 1.0),
            description=self.label,
            detail=detail,
        )
        if fraction >= 1.0:
            self.close()

    def messages(self, done: int, total: int | None) -> None:
        """The reader's callback: messages read of ``total`` (None: unknown)."""
        self("reading", done / total if total else 0.0)

    def close(self) -> None:
        """Stop drawing (idempotent); the bar stays on screen as it was."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        self._stage_start.clear()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_SUBJECT = re.compile(r"^(drone|emitter) (\S+) (.+)$")


def group_warnings(lines: Iterable[str], limit: int | None = None) -> list[str]:
    """The solve's warnings in short form: the same warning about several drones or
    emitters becomes one line naming them all (``drones d1, d2 unobservable: ...``).

    Args:
        lines: the warnings, in order (repeats already counted, as in report.json).
        limit: at most this many lines; the rest are counted in a last line.
    """
    groups: dict[tuple[str, str], list[str]] = {}
    order: list[tuple[str, str]] = []
    for line in lines:
        m = _SUBJECT.match(line)
        key = (m.group(1), m.group(3)) if m else ("", line)
        if key not in groups:
            groups[key] = []
            order.append(key)
        if m:
            groups[key].append(m.group(2))
    out = []
    for kind, rest in order:
        names = groups[(kind, rest)]
        if not kind:
            out.append(rest)
        elif len(names) == 1:
            out.append(f"{kind} {names[0]} {rest}")
        else:
            verb, _, tail = rest.partition(" ")
            plural = {"has": "have", "is": "are"}.get(verb)
            rest = f"{plural} {tail}" if plural else rest
            out.append(f"{kind}s {', '.join(names)} {rest}")
    if limit is not None and len(out) > limit:
        out = [*out[:limit], f"{len(out) - limit} more warnings (all in report.json)"]
    return out


def nees_warning(evaluation: dict[str, Any] | None) -> str | None:
    """One line when the mean emitter NEES is outside its 95 % band (with truth only)."""
    if not evaluation or evaluation.get("mean_nees") is None:
        return None
    mean, (lo, hi) = evaluation["mean_nees"], evaluation["nees_bounds_95"]
    if lo <= mean <= hi:
        return None
    which = "too small (overconfident)" if mean > hi else "too large (conservative)"
    return (
        f"mean emitter NEES {mean:.2f} is outside its 95% band {lo:.2f}..{hi:.2f}: "
        f"the covariances look {which}"
    )
