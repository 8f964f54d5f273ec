"""Time-boxed pieces of work: what may still start before this piece of GPU time runs out.

A hardening run is a sequence of units (a PPO round, an attack, a re-score),
each of which leaves its result on disk, so any process can stop between units
and a later one resumes. A :class:`Pacer` says whether the next unit may start:
the first unit of a piece always does (every piece makes progress); a later one
only if its estimated duration still fits. Estimates start from a preset's
guesses and grow to the longest such unit seen in this process. Searches are
paced chunk by chunk (:meth:`Pacer.search_should_stop`, for ``run_search``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping

SEARCH_CHUNK_MARGIN = 1.25  # a chunk is started only if 1.25× the longest one seen still fits


class Pacer:
  """Decides whether another unit of work fits in this piece.

  Args:
    seconds: the piece's length (None: no limit).
    estimates: kind -> seconds a unit of that kind is expected to take, before
      one has been timed here (a kind without one is assumed to fit).
    max_units: stop after this many units (tests; None: no limit).
    clock: seconds, monotonic (tests pass a fake one).
  """

  def __init__(self, seconds: float | None = None, estimates: Mapping[str, float] | None = None, *,
               max_units: int | None = None, clock: Callable[[], float] = time.monotonic):
    if seconds is not None and not seconds > 0:
      raise ValueError(f"a piece needs a positive length in seconds or None, got {seconds!r}")
    if max_units is not None and max_units < 1:
      raise ValueError(f"max_units must be >= 1 or None, got {max_units!r}")
    self.seconds = seconds
    self.estimates = dict(estimates or {})
    self.max_units = max_units
    self.clock = clock
    self.started = clock()
    self.units = 0
    self.stopped = False  # set by stop(), e.g. from a signal handler
    self.log: list[dict] = []  # {kind, seconds} of every unit finished here

  def remaining(self) -> float:
    """Seconds left in this piece (inf without a limit)."""
    return float("inf") if self.seconds is None else self.seconds - (self.clock() - self.started)

  def stop(self) -> None:
    """No further unit starts, and a running search stops after its chunk."""
    self.stopped = True

  def may_start(self, kind: str) -> bool:
    """Whether a unit of ``kind`` may start now."""
    if self.stopped or (self.max_units is not None and self.units >= self.max_units):
      return False
    return self.units == 0 or self.remaining() >= self.estimates.get(kind, 0.0)

  @contextlib.contextmanager
  def unit(self, kind: str) -> Iterator[None]:
    """Times one unit of ``kind`` (call :meth:`may_start` first); its duration updates the estimate."""
    self.units += 1
    start = self.clock()
    yield
    seconds = self.clock() - start
    self.estimates[kind] = max(self.estimates.get(kind, 0.0), seconds)
    self.log.append({"kind": kind, "seconds": seconds})

  def search_should_stop(self) -> Callable[[], bool]:
    """A ``should_stop`` for :func:`mjx_attack.search.run_search` (polled before every chunk).

    The first poll (right after compilation) lets the search start; a later one
    stops it when the pacer was stopped or when the longest chunk so far (the
    time between polls, checkpointing included) would not fit ``1.25×`` into
    what is left of the piece.
    """
    last = {"poll": None, "longest": 0.0}

    def should_stop() -> bool:
      now = self.clock()
      if last["poll"] is not None:
        last["longest"] = max(last["longest"], now - last["poll"])
      last["poll"] = now
      if self.stopped:
        return True
      return last["longest"] > 0 and self.remaining() < SEARCH_CHUNK_MARGIN * last["longest"]

    return should_stop
