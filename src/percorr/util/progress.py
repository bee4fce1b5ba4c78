"""A minimal progress bar on stderr (no dependency; silent when stderr is not a terminal
unless forced)."""

from __future__ import annotations

import sys
import time
from types import TracebackType


class Progress:
    """``with Progress(total, "label") as bar: bar.update(done)``. Prints at most ~10 times/s."""

    def __init__(self, total: int, label: str, enabled: bool = True) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self._last = 0.0
        self._t0 = time.perf_counter()
        self._done = 0
        self._tty = sys.stderr.isatty()

    def __enter__(self) -> Progress:
        self._t0 = time.perf_counter()
        return self

    def update(self, done: int, extra: str = "") -> None:
        self._done = done
        now = time.perf_counter()
        # On a terminal redraw ~10 times a second; in a log, one line every ~10 seconds.
        gap = 0.1 if self._tty else 10.0
        if not self.enabled or now - self._last < gap:
            return
        self._last = now
        self._print(extra, end="" if self._tty else "\n")

    def _print(self, extra: str = "", end: str = "") -> None:
        frac = min(self._done / self.total, 1.0)
        width = 28
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        elapsed = time.perf_counter() - self._t0
        sys.stderr.write(
            f"\r{self.label} [{bar}] {self._done}/{self.total} {elapsed:5.1f}s {extra}{end}"
        )
        sys.stderr.flush()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.enabled:
            self._print(end="\n")
