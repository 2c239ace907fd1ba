"""Progress of a long run on stderr: a ``tqdm`` bar with the ETA and the speed in its postfix.

The bar's own rate includes the first segment, which also compiles; the postfix's ETA and speed
are measured from the first report on, so they describe the steady run.  On a terminal the bar is
redrawn in place; on a pipe or a log file it writes one line every 10 s (and the last one).
"""

from __future__ import annotations

import math
import sys
import time

from tqdm import tqdm


class _Lines:
    """A text stream for tqdm on a non-terminal: each refresh becomes one line (no carriage returns)."""

    def __init__(self, stream):
        self.stream, self.open = stream, False

    def write(self, s):
        if s.startswith("\r"):
            s = s[1:]
            if self.open and s.strip():
                self.stream.write("\n")
        if s.strip():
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


class Progress:
    """``update(done, note)`` with ``done`` in work units out of ``total_work``.

    ``lane_steps_per_unit`` turns units into lane-steps for the speed (None when a unit is
    simulated time, as with adaptive steps: the speed is then cells/s).
    """

    def __init__(self, total_work: int, n_cells: int, lane_steps_per_unit: float | None, enabled: bool = True,
                 stream=None, desc: str = ""):
        self.total, self.n_cells, self.lsu = int(total_work), n_cells, lane_steps_per_unit
        self.enabled = enabled
        stream = stream or sys.stderr
        tty = hasattr(stream, "isatty") and stream.isatty()
        self.rate_t0, self.rate_w0 = None, 0
        self.done = 0
        self.bar = None
        if enabled:
            self.bar = tqdm(total=max(self.total, 1), file=stream if tty else _Lines(stream), desc=desc or None,
                            mininterval=0.2 if tty else 10.0, ascii=not tty, dynamic_ncols=tty,
                            bar_format="{desc}{percentage:5.1f}%|{bar:24}| {elapsed}{postfix}",
                            leave=True, smoothing=0)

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
        if not math.isfinite(rate):
            speed = "compiling/warming up"
        elif self.lsu is None:
            speed = f"{rate * self.n_cells / max(self.total, 1):.3g} cells/s"
        else:
            speed = f"{rate * self.lsu:.3g} lane-steps/s"
        self.bar.set_postfix_str(f"{note}  {speed}  ETA {fmt_s(eta)}".strip(), refresh=False)
        self.bar.update(step)
        if done_work >= self.total:
            self.close()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
