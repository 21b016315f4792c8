"""Progress reporting: the one protocol every stage reports to (``mov3d.executor`` forwards workers' counts to it).

The library takes a ``Progress`` and never prints: ``set_total``, ``update``, ``set_postfix_str`` for the steps of
one piece of work, and ``stage(name)`` for work made of named parts (a build's stages, the demo's sources), which
returns the reporter of that part. The CLI renders it: a ``StepProgress`` for one piece of work,

* on a terminal it is a tqdm bar (on stderr);
* otherwise (a pipe, a CI log, ``make demo > log``) it writes one INFO line to the ``mov3d.progress`` logger
  every ``every`` steps and at the end: ``pretrain: step 120/600 (20%) loss=3.0661 | 35.9 samples/s |
  ETA 2m13s``. The CLI shows that logger at INFO even without ``-v``.

``samples/s`` is ``steps/s x batch`` when a batch size is given, else the rate of the unit itself
(``episodes/s``). An update arriving before any work was timed (a resumed run reporting the steps already
done) is an offset, not counted in the rate.

``Stages`` renders work made of parts: each ``stage(name)`` (``ingest demo/objaverse``, ``render``, ...) closes
the previous part's ``StepProgress`` and opens the next (announcing it first, when given an ``announce``). ``show_warnings_once`` makes a repeating third-party warning (Meta-World's
``UserWarning: Constant(s) may be too high``) print once per process.
"""

from __future__ import annotations

import logging
import math
import sys
import time
import warnings
from collections.abc import Callable

log = logging.getLogger("mov3d.progress")


class Progress:
    """What the library needs from a progress reporter; this base class does nothing (tests pass it, or None)."""

    def set_total(self, total: int) -> None: ...

    def update(self, n: int = 1) -> None: ...

    def set_postfix_str(self, s: str) -> None: ...

    def stage(self, name: str) -> "Progress":
        """The reporter of a named part of this work (one per part, in order); here, one that does nothing."""
        return Progress()


def stage_of(progress: Progress | None, name: str) -> Progress | None:
    """``progress.stage(name)``, or None without a reporter (library functions take ``progress=None``)."""
    return None if progress is None else progress.stage(name)


def format_duration(seconds: float) -> str:
    """``75`` -> ``1m15s``; ``3725`` -> ``1h02m``; under a minute -> ``42s``."""
    s = int(round(max(0.0, seconds)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class StepProgress(Progress):
    """A tqdm bar on a TTY; otherwise a log line every ``every`` steps (step, postfix e.g. loss, rate, ETA).

    ``desc`` names the step (``pretrain``), ``unit`` what is counted (``step``, ``episode``), ``batch`` the
    samples per step (then the rate reads ``samples/s``). ``every`` defaults to a tenth of the total
    (at least 1). ``tty`` defaults to ``sys.stderr.isatty()``. A step that ends within ``quiet_s`` seconds of
    its start writes no line at all (``verify`` of three shards is not worth a log).
    """

    def __init__(self, desc: str, unit: str = "step", total: int | None = None, every: int | None = None,
                 batch: int | None = None, tty: bool | None = None, clock=time.perf_counter, quiet_s: float = 1.0):
        self.desc, self.unit, self.batch, self._every, self.quiet_s = desc, unit, batch, every, quiet_s
        self.tty = sys.stderr.isatty() if tty is None else tty
        self._clock = clock
        self.n = self.total = self._n0 = self._last = self._updates = 0  # _last: n at the last log line
        self._due: float | None = None  # when a line became due (written with that step's postfix)
        self._wrote = False
        self.postfix = ""
        self._t0 = clock()
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=0, desc=desc, unit=unit, dynamic_ncols=True, file=sys.stderr)
        if total is not None:
            self.set_total(total)

    # -- the Progress interface
    def set_total(self, total: int) -> None:
        self.total = int(total)
        self.n = self._n0 = self._last = self._updates = 0
        self._due = None
        self._t0 = self._clock()
        if self.bar is not None:
            self.bar.reset(total=self.total)

    def update(self, n: int = 1) -> None:
        if self._updates == 0 and n > 1:  # a resume offset / items already done: not part of the rate
            self._n0 = self._last = self.n + n
            self._t0 = self._clock()
        if self._due is not None:  # the previous step's line, which no postfix followed
            self._log()
        self._updates += 1
        self.n += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.n - self._last >= self.every or (self.total and self.n >= self.total > self._last):
            self._due = self._clock()  # written at the step's set_postfix_str (its loss), else at the next update/close

    def set_postfix_str(self, s: str) -> None:
        self.postfix = s
        if self.bar is not None:
            self.bar.set_postfix_str(s)
        elif self._due is not None:
            self._log()

    # -- non-TTY lines
    @property
    def every(self) -> int:
        if self._every:
            return self._every
        return max(1, math.ceil(self.total / 10)) if self.total else 1

    def rate(self, now: float | None = None) -> float:
        """Units per second since the first timed update (until ``now``, default: the clock)."""
        dt = (self._clock() if now is None else now) - self._t0
        return (self.n - self._n0) / dt if dt > 0 else 0.0

    def line(self, now: float | None = None) -> str:
        """The log line for the current state (its rate and ETA as of ``now``)."""
        total = f"/{self.total} ({100 * self.n / self.total:.0f}%)" if self.total else ""
        parts = [f"{self.desc}: {self.unit} {self.n}{total}" + (f" {self.postfix}" if self.postfix else "")]
        r = self.rate(now)
        if r > 0:
            parts.append(f"{r * self.batch:.1f} samples/s" if self.batch else f"{r:.2f} {self.unit}s/s")
            if self.total and self.n < self.total:
                parts.append(f"ETA {format_duration((self.total - self.n) / r)}")
        return " | ".join(parts)

    def _log(self) -> None:
        now, self._due = self._due, None  # the line is about the step that made it due
        self._last = self.n
        if ((self._clock() if now is None else now) - self._t0) >= self.quiet_s or self._wrote:
            self._wrote = True
            log.info(self.line(now))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.n > self._last:
            self._log()

    def __enter__(self) -> "StepProgress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Stages(Progress):
    """Work made of named parts: ``stage("ingest demo/objaverse")`` closes the previous part's ``StepProgress``,
    calls ``announce(name)`` (the CLI prints ``[build] render``) and opens a new one. A context manager: leaving
    it closes the last bar."""

    def __init__(self, unit: str = "file", tty: bool | None = None, announce: Callable[[str], None] | None = None):
        self.unit, self.tty, self.announce = unit, tty, announce
        self.current: StepProgress | None = None

    def stage(self, name: str) -> StepProgress:
        self.close()
        if self.announce is not None:
            self.announce(name)
        self.current = StepProgress(name, self.unit, tty=self.tty)
        return self.current

    def close(self) -> None:
        if self.current is not None:
            self.current.close()
            self.current = None

    def __enter__(self) -> "Stages":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def show_warnings_once() -> None:
    """Print each distinct warning (category and text) once per process.

    Python's default action is once per code location, but every ``warnings.catch_warnings()`` block (torch
    and the simulators enter them often) forgets what was shown -- the ``once`` action's registry too -- so a
    warning raised in a loop (Meta-World's policies) repeats. This wraps ``warnings.showwarning`` with a
    memory of its own, which those blocks keep (they save and restore the same function).
    """
    if getattr(warnings.showwarning, "_mov3d_once", False):
        return
    original = warnings.showwarning
    shown: set = set()

    def showwarning(message, category, filename, lineno, file=None, line=None):
        key = (category, str(message))
        if key in shown:
            return
        shown.add(key)
        original(message, category, filename, lineno, file, line)

    showwarning._mov3d_once = True
    warnings.showwarning = showwarning
