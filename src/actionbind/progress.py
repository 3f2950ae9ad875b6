"""Progress reports: a tqdm bar on a terminal, plain periodic lines anywhere else.

Piped to a file (a sweep's log, CI, ``nohup``), a tqdm bar writes a carriage-return update several times a
second, and the log fills with them. :func:`progress_bar` takes tqdm's arguments and returns a tqdm bar when
standard error is a terminal, else a :class:`PlainProgress` that prints a line at the first update (the work has
started), then one a minute and one at the end, with the same counts, rate and postfix.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from tqdm import tqdm

PLAIN_INTERVAL = 60.0
"""Seconds between two plain progress lines."""


class PlainProgress:
    """The part of tqdm's interface the project uses, as one line every ``interval`` seconds on ``file``."""

    def __init__(self, total: int | None = None, desc: str = "", unit: str = " it", initial: int = 0,
                 disable: bool = False, file=None, interval: float = PLAIN_INTERVAL, **_: Any):
        self.total, self.desc, self.unit, self.n, self.disable = total, desc, unit.strip() or "it", initial, disable
        self.file, self.interval, self.postfix = file, interval, ""
        self._start = self._last = time.monotonic()
        self._start_n = initial
        self._closed = False

    def _line(self) -> str:
        elapsed = time.monotonic() - self._start
        rate = (self.n - self._start_n) / elapsed if elapsed > 0 else 0.0
        of = f"/{self.total}" if self.total else ""
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        return (f"{self.desc}: {self.n}{of} {self.unit}{pct}, {elapsed:.0f} s, {rate:.3g} {self.unit}/s"
                + (f", {self.postfix}" if self.postfix else ""))

    def _emit(self) -> None:
        print(self._line(), file=self.file or sys.stderr, flush=True)
        self._last = time.monotonic()

    def update(self, n: int = 1) -> None:
        first = self.n == self._start_n
        self.n += n
        if not self.disable and (first or time.monotonic() - self._last >= self.interval):
            self._emit()

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        if not self._closed and not self.disable and self.n > self._start_n:
            self._emit()
        self._closed = True

    def __enter__(self) -> "PlainProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @staticmethod
    def write(text: str, file=None) -> None:
        print(text, file=file or sys.stderr, flush=True)


def on_terminal(file=None) -> bool:
    stream = file or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


def progress_bar(**kwargs: Any):
    """A tqdm bar on a terminal, else a :class:`PlainProgress` with the same arguments."""
    return tqdm(**kwargs) if on_terminal(kwargs.get("file")) else PlainProgress(**kwargs)


def progress_iter(iterable, **kwargs: Any):
    """Iterate ``iterable`` with a progress report (tqdm on a terminal, plain lines elsewhere)."""
    if on_terminal(kwargs.get("file")):
        yield from tqdm(iterable, **kwargs)
        return
    if "total" not in kwargs and hasattr(iterable, "__len__"):
        kwargs["total"] = len(iterable)
    with PlainProgress(**kwargs) as bar:
        for item in iterable:
            yield item
            bar.update(1)


def write(text: str) -> None:
    """A message between progress reports (``tqdm.write`` on a terminal, a plain line elsewhere)."""
    if on_terminal():
        tqdm.write(text)
    else:
        PlainProgress.write(text)
