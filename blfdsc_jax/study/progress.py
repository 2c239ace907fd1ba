"""Progress of a long run on stderr: a ``tqdm`` bar with the ETA and the speed in its postfix.

The bar's own rate includes the first segment, which also compiles; the postfix's ETA and speed
are measured from the first report on, so they describe the steady run.  The last state says
``done`` with the steady speed, or, for work that finished at its first report (a one-chunk sweep),
the average over the whole run.  On a terminal the bar is redrawn in place; on a pipe or a log file
it writes one line every 10 s (and the last one).
"""

from __future__ import annotations

import math
import sys
import time

from tqdm import tqdm


class _Lines:
    """A text stream for tqdm on a non-terminal: each refresh becomes one line (no carriage returns)."""

    def __init__(self, stream):
        self.stream, self.open, self.last = stream, False, None

    def write(self, s):
        if s.startswith("\r"):
            s = s[1:]
            if self.open and s.strip():
                self.stream.write("\n")
                self.open = False
        if s.strip() and s.strip() != self.last:  # close() redraws the last state: once is enough
            self.last = s.strip()
            self.stream.write(s.rstrip(" "))
            self.open = not s.endswith("\n")
        elif s.endswith("\n") and self.open:
            self.stream.write("\n")
            self.open = False

    def flush(self):
        self.stream.flush()


def fmt_s(s: float) -> str:
    """Seconds as ``1m05s`` or ``2h03m`` (``--`` when unknown)."""
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def lane_steps_speed(lane_steps_per_unit: float):
    """Speed text for work counted in units of ``lane_steps_per_unit`` lane-steps."""
    return lambda units_per_s: f"{units_per_s * lane_steps_per_unit:.3g} lane-steps/s"


def cells_speed(cells_per_unit: float):
    """Speed text for work whose units each complete ``cells_per_unit`` cells."""
    return lambda units_per_s: f"{units_per_s * cells_per_unit:.3g} cells/s"


def sim_time_speed(seconds_per_unit: float):
    """Speed text for work counted in simulated time (``seconds_per_unit`` each)."""
    return lambda units_per_s: f"{units_per_s * seconds_per_unit:.3g} simulated s/s"


class Progress:
    """``update(done, note)`` with ``done`` in work units out of ``total_work``.

    ``speed(units_per_s) -> text`` says what a unit is worth (:func:`lane_steps_speed`,
    :func:`cells_speed`, :func:`sim_time_speed`).  ``delay``: show nothing for runs shorter than
    that many seconds.  ``average``: the speed is the whole run's average from the start (work
    done in parallel, a Dask cluster's chunks: two finishing a moment apart say nothing of the
    rate), not the rate after the first report.
    """

    def __init__(self, total_work: int, speed=None, enabled: bool = True, stream=None, desc: str = "",
                 delay: float = 0.0, average: bool = False):
        self.total, self.speed = int(total_work), speed
        self.enabled = enabled
        stream = stream or sys.stderr
        tty = hasattr(stream, "isatty") and stream.isatty()
        self.stream, self.t_start = stream, time.perf_counter()
        self.rate_t0, self.rate_w0 = (self.t_start, 0) if average else (None, 0)
        self.average = average
        self.done = 0
        self.bar = None
        if enabled:
            self.bar = tqdm(total=max(self.total, 1), file=stream if tty else _Lines(stream), desc=desc or None,
                            mininterval=0.2 if tty else 10.0, ascii=not tty, dynamic_ncols=tty,
                            bar_format="{desc}{percentage:5.1f}%|{bar:24}| {elapsed}{postfix}",
                            leave=True, smoothing=0, delay=delay)

    def update(self, done_work: int, note: str = ""):
        now = time.perf_counter()
        if self.rate_t0 is None:  # the first report includes compilation: measure the rate after it
            self.rate_t0, self.rate_w0 = now, done_work
            rate = eta = float("nan")
        else:
            el = now - self.rate_t0
            rate = (done_work - self.rate_w0) / el if el > 0 else float("nan")
            eta = (self.total - done_work) / rate if rate and rate > 0 else float("nan")
        step, self.done = done_work - self.done, done_work
        if self.bar is None:
            return
        final = done_work >= self.total
        if math.isfinite(rate):
            speed = (self.speed(rate) + (" on average" if self.average else "")) if self.speed else ""
        elif final:  # all done at the first report: no steady rate, the whole run's average instead
            elapsed = now - self.t_start
            speed = f"{self.speed(self.total / elapsed)} on average" if self.speed and elapsed > 0 else ""
        else:
            speed = "warming up"  # the first segment: compiled or loaded from the cache, no speed yet
        self.bar.set_postfix_str(f"{note}  {speed}  {'done' if final else 'ETA ' + fmt_s(eta)}".strip(),
                                 refresh=False)
        self.bar.update(step)
        if final:
            self.close()

    def write(self, text: str) -> None:
        """One line on the bar's stream, the bar (if shown) cleared and redrawn around it; safe from
        another thread (tqdm's lock)."""
        if self.bar is not None:
            self.bar.write(text, file=self.bar.fp)
        else:
            print(text, file=self.stream, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
