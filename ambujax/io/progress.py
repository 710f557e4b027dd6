"""Progress of a long counted loop on stderr — a tqdm bar on a terminal, plain periodic lines
when piped — for the command line and the library's own long loops (a sweep's chunks)."""

from __future__ import annotations

import math
import sys
import time


class Progress:
    """Progress of a counted loop on stderr: a tqdm bar on a terminal; else plain lines (no
    carriage returns), one at the first step, every `every` steps (default: a tenth of the run,
    at most 10), whenever `every_s` s have passed since the last one, on every step `update`
    marks as `notable`, and a last line from `close`.

    `update(n, text)`: step `n` (1-based, of `total`) is done; `text` describes it."""

    def __init__(self, total: int, desc: str, stream=None, unit: str = "it", every=None,
                 every_s: float = 60.0, tty=None):
        self.total, self.desc = int(total), desc
        self.stream = sys.stderr if stream is None else stream
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None \
            else tty
        self.every = max(1, int(every if every is not None else min(10, math.ceil(total / 10))))
        self.every_s, self.unit = every_s, unit
        self.bar = None
        self.last = None  # (n, text) of the last step
        self.said = None  # the step of the last plain line
        self.t0 = self.t_said = time.perf_counter()

    def update(self, n: int, text: str = "", notable: bool = False) -> None:
        now = time.perf_counter()
        if self.tty:
            if self.bar is None:
                from tqdm import tqdm

                self.bar = tqdm(total=self.total, initial=n - 1, desc=self.desc,
                                file=self.stream, unit=self.unit, dynamic_ncols=True,
                                leave=True)
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(n - self.bar.n)
        elif (self.said is None or n % self.every == 0 or n == self.total or notable
              or now - self.t_said >= self.every_s):
            print(self._line(n, text), file=self.stream, flush=True)
            self.said, self.t_said = n, now
        self.last = (n, text)

    def _line(self, n, text):
        return f"{self.desc}: {n}/{self.total} {self.unit}  {text}".rstrip()

    def close(self, summary: str | None = None) -> None:
        """End the bar (a terminal) or give the last step's line if it was not given; then
        `summary` (if any) with the time taken."""
        if self.bar is not None:
            self.bar.close()
        elif self.last is not None and self.said != self.last[0]:
            print(self._line(*self.last), file=self.stream, flush=True)
        if summary:
            print(f"{self.desc}: {summary} in {time.perf_counter() - self.t0:.4g} s",
                  file=self.stream, flush=True)
