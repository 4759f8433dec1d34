"""Progress of a long render as it goes: ``torchvec.render(scene, ..., progress=True)``.

A 512x512 direct-lighting render of the benchmark cow takes ~20 s on two cores, nearly all
of it in shadow beams, and a 1024x1024 one four times that. ``progress`` shows where it is:

- ``True``: a tqdm bar per stage on stderr;
- a callable ``progress(stage, done, total)``, called as work completes (a GUI, a log);
- ``False`` / ``None`` (the default): nothing.

Stages, in order: ``"visibility"`` (the pixels' visible polygons: one step), then in
``mode="direct"`` ``"shading"`` (shading points of the first pass, whose shadow beams are
traced in chunks) and, when refinement runs, ``"refining"`` (the sub-pixel points). A
stage's ``total`` can grow while it runs (refinement finds its points batch by batch);
``done`` never passes it. The report lives in a context variable, so the library's inner
functions need no extra argument, and renders in other threads do not see each other's.
"""

from __future__ import annotations

import contextlib
from contextvars import ContextVar
from typing import Callable, Iterator

__all__ = ["Progress", "current", "reporting"]

ProgressCallback = Callable[[str, int, int], None]

# The stages a render reports, in order, with the unit of their counts.
STAGES = {"visibility": "step", "shading": "point", "refining": "point"}


class Progress:
    """Work done per stage, handed to ``callback(stage, done, total)`` on every change."""

    def __init__(self, callback: ProgressCallback) -> None:
        self._callback = callback
        self.stage: str | None = None
        self.done = 0
        self.total = 0

    def begin(self, stage: str, total: int = 0) -> None:
        """Start ``stage`` with ``total`` units of work known so far."""
        self.stage, self.done, self.total = stage, 0, int(total)
        self._report()

    def add_total(self, units: int) -> None:
        """More work found in the current stage."""
        if units:
            self.total += int(units)
            self._report()

    def advance(self, units: int) -> None:
        """``units`` of the current stage done (clamped to its total)."""
        if units > 0:
            self.done = min(self.total, self.done + int(units))
            self._report()

    def reach(self, done: int) -> None:
        """The current stage has done at least ``done`` units (clamped to its total)."""
        self.advance(done - self.done)

    def _report(self) -> None:
        if self.stage is not None:
            self._callback(self.stage, self.done, self.total)


class _Bars:
    """The ``progress=True`` reporter: one tqdm bar per stage, closed when the next begins."""

    def __init__(self) -> None:
        self._bar = None
        self._stage: str | None = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        from tqdm import tqdm  # a dependency of the package; imported only when asked for

        if stage != self._stage:
            self.close()
            self._stage = stage
            unit = STAGES.get(stage, "step")
            self._bar = tqdm(total=total, desc=f"torchvec {stage}", unit=unit, unit_scale=unit == "point", leave=True)
        bar = self._bar
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


_current: ContextVar[Progress | None] = ContextVar("torchvec_progress", default=None)


def current() -> Progress | None:
    """The progress of the render running in this context, or None."""
    return _current.get()


@contextlib.contextmanager
def reporting(progress) -> Iterator[Progress | None]:
    """Report the enclosed render's progress as ``progress`` asks (see the module docstring).

    Raises:
        TypeError: ``progress`` is neither a bool, None nor a callable.
    """
    if progress is None or progress is False:
        yield None
        return
    bars = None
    if progress is True:
        bars = _Bars()
        callback = bars
    elif callable(progress):
        callback = progress
    else:
        raise TypeError(f"progress must be a bool or a callable (stage, done, total), got {type(progress).__name__}")
    state = Progress(callback)
    token = _current.set(state)
    try:
        yield state
    finally:
        _current.reset(token)
        if bars is not None:
            bars.close()


def begin(stage: str, total: int = 0) -> None:
    """:meth:`Progress.begin` on the current render's progress, if any."""
    p = _current.get()
    if p is not None:
        p.begin(stage, total)


def add_total(units: int) -> None:
    """:meth:`Progress.add_total` on the current render's progress, if any."""
    p = _current.get()
    if p is not None:
        p.add_total(units)


def advance(units: int) -> None:
    """:meth:`Progress.advance` on the current render's progress, if any."""
    p = _current.get()
    if p is not None:
        p.advance(units)
