"""Progress of a compiled study, reported to the caller's callable.

A compiled function cannot hold a Python callable without compiling again
for every new one, so the study takes a :class:`Reporter`'s ``channel``, an
integer array, and its host callback hands each tick to the reporter open
on that channel. Each call of ``tune``, ``sweep`` or ``pareto`` opens its
own, so two tunings in two threads report to their own callables.
A call without a callable runs programs that have no host callback, which
JAX's on-disk compilation cache can keep (it skips those that have one).
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable

import jax
import jax.numpy as jnp

STAGES = ("GA", "refinement")

# The reporters open now, by channel: entries live as long as their call.
_OPEN: dict[int, Reporter] = {}
_OPEN_LOCK = threading.Lock()
_CHANNELS = itertools.count(1)


def check_progress(progress):
    """ValueError unless ``progress`` is None or a callable."""
    if progress is not None and not callable(progress):
        raise ValueError("progress must be None or a callable (stage, done, total)")


class Reporter:
    """``progress(stage, done, total)`` for the ticks of one call's studies;
    a context manager that opens its channel for the call's duration.
    Chunks on several devices report from their own threads: one at a time."""

    def __init__(self, progress: Callable | None):
        check_progress(progress)
        self._progress = progress
        self._lock = threading.Lock()
        self.channel = next(_CHANNELS) if progress is not None else 0

    @property
    def reports(self) -> bool:
        """Whether there is a callable to report to: the compiled study
        calls back to the host only then."""
        return self._progress is not None

    def __enter__(self):
        if self._progress is not None:
            with _OPEN_LOCK:
                _OPEN[self.channel] = self
        return self

    def __exit__(self, *exc):
        with _OPEN_LOCK:
            _OPEN.pop(self.channel, None)

    def report(self, stage: str, done: int, total: int):
        with self._lock:
            self._progress(stage, done, total)

    def token(self):
        """The channel as the study's argument (an int32 scalar)."""
        return jnp.asarray(self.channel, jnp.int32)


def _forward(channel, stage, done, total):
    with _OPEN_LOCK:
        reporter = _OPEN.get(int(channel))
    if reporter is not None:
        reporter.report(STAGES[stage], int(done), total)


def tick(channel, stage: int, done, total: int):
    """Inside a compiled study: report ``done`` of ``total`` of ``stage``
    (0 the GA's generations, 1 the refinement's steps) on ``channel``."""
    jax.debug.callback(lambda c, d: _forward(c, stage, d, total), channel, done)
