"""Progress bar and stage timer of a run (rich; silent when off).
"""
from __future__ import annotations

import time
from contextlib import contextmanager




class Progress:
    """rich progress bar over stages and points; silent when disabled."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._p = None
        self._stage = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
            self._p = Progress(TextColumn("{task.description:<32}"), BarColumn(), MofNCompleteColumn(),
                               TimeElapsedColumn(), transient=False)
            self._p.__enter__()
        return self

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)

    def stage(self, name: str, total: int | None = None):
        if self._p is None:
            return
        if self._stage is not None:
            self._p.update(self._stage, completed=self._p.tasks[-1].total or 1)
        self._stage = self._p.add_task(name, total=total or 1)

    def advance(self, n: int = 1):
        if self._p is not None and self._stage is not None:
            self._p.advance(self._stage, n)

    def done(self):
        if self._p is not None and self._stage is not None:
            t = self._p.tasks[-1]
            self._p.update(self._stage, completed=t.total)


class StageTimer:
    def __init__(self):
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
