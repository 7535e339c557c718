"""What the tool is doing now, on stderr: one updating line on a terminal, plain lines otherwise.

Every phase that takes more than a moment goes through here: ``phase(label)`` for a step without
a count (generate, compile, QEMU start, figures), ``Progress(label)`` for the closed loop
(called with done, total). On a terminal both are tqdm bars that clear themselves when done,
so the line is reused by the next phase; on a pipe or a file each phase is one plain line
(the loop: one line when it starts and one when it ends), so logs stay readable.
"""
from __future__ import annotations

import contextlib
import contextvars
import os
import sys
import time

from tqdm import tqdm


def _interactive(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _size(stream) -> dict:
    """{} (tqdm sizes the line) on a terminal that reports its size; 80 x 24 on one that reports 0
    (a pseudo-terminal nobody sized), where tqdm would draw nothing."""
    try:
        size = os.get_terminal_size(stream.fileno())
        if size.columns > 0 and size.lines > 0:
            return {}
    except (AttributeError, ValueError, OSError):
        pass
    return dict(ncols=80, nrows=24)


_QUIET = contextvars.ContextVar("hemsmc_phases_quiet", default=False)


@contextlib.contextmanager
def quiet():
    """Phases inside say nothing: a step repeated for every sample of a sweep, whose own lines count the
    samples."""
    token = _QUIET.set(True)
    try:
        yield
    finally:
        _QUIET.reset(token)


@contextlib.contextmanager
def phase(label: str, stream=None):
    """Say `label` while the block runs (nothing inside quiet())."""
    if _QUIET.get():
        yield
        return
    stream = stream or sys.stderr
    if not _interactive(stream):
        print(f"{label} ...", file=stream, flush=True)
        yield
        return
    bar = tqdm(total=None, desc=label, file=stream, leave=False, bar_format="{desc} ... {elapsed}",
               **_size(stream))
    try:
        yield
    finally:
        bar.close()


class Progress:
    """A counted phase: call with (done, total); the bar (or the end line) closes at done == total."""

    def __init__(self, label: str, stream=None, unit: str = "step"):
        self.label = label
        self.stream = stream or sys.stderr
        self.unit = unit
        self.interactive = _interactive(self.stream)
        self._bar = None
        self._start = None
        self._done = 0
        self._total = None

    def __call__(self, done: int, total: int, **postfix) -> None:
        """postfix: name=value pairs shown after the bar (a terminal only), e.g. overruns=0."""
        if self._start is None:
            self._start = time.perf_counter()
            self._total = total
            if self.interactive:
                self._bar = tqdm(total=total, desc=self.label, file=self.stream, leave=False,
                                 unit=self.unit, mininterval=0.1, **_size(self.stream))
            else:
                print(f"{self.label}: {total} {self.unit}s ...", file=self.stream, flush=True)
        if self._bar is not None:
            if postfix:
                self._bar.set_postfix(postfix, refresh=False)
            self._bar.update(done - self._done)
        self._done = done
        if done >= total:
            self.close()

    def close(self) -> None:
        """End the phase (also when it stopped short: then the bar goes without an end line)."""
        if self._start is None:
            return
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self._done >= self._total:
            print(f"{self.label}: done in {time.perf_counter() - self._start:.2f} s", file=self.stream,
                  flush=True)
        self._start = None
