"""The local engine: the calling process for one worker, a process pool for more.

The pool starts on the engine's first parallel call and serves every later one (a stage that
hands out its work in ordered windows, as the label stage does through ``map_ordered``, calls
it once a window): measured, a pool started per window made ``fierce label --workers 2`` 3x
slower than one process on a 120-execution corpus, every start paying the workers' imports.
It is shut down by :meth:`LocalEngine.close` (or leaving a ``with`` block), else when the
engine is collected or the interpreter exits. Workers never outlive the run: each watches the
process that started the pool and exits the moment it is gone (``kill -9`` included), so no
orphan keeps working on a dead run's files.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")


def _exit_with(pid: int) -> None:
    """Block until process ``pid`` ends, then end this one at once."""
    try:
        pidfd = os.pidfd_open(pid)  # readable when the process exits; no pid-reuse race
    except (AttributeError, OSError):
        while True:  # no pidfd (old kernel or not Linux): poll
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.5)
    else:
        select.select([pidfd], [], [])
    os._exit(1)


def _watch_parent(pid: int) -> None:
    threading.Thread(target=_exit_with, args=(pid,), daemon=True, name="fierce-parent").start()


class LocalEngine:
    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # forkserver: workers start clean (no copied threads or locks from the caller)
            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("forkserver"),
                initializer=_watch_parent,
                initargs=(os.getpid(),),
            )
            weakref.finalize(self, self._pool.shutdown)
        return self._pool

    def close(self) -> None:
        """Shut the worker pool down (a later call starts a new one)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> LocalEngine:
        return self

    def __exit__(self, *_) -> None:
        self.close()

    def map_unordered(
        self,
        stage: Callable[[Item], Result],
        items: Iterable[Item],
        on_failure: Callable[[Item, Exception], Result] | None = None,
    ) -> Iterator[Result]:
        """``stage(item)`` for every item, in completion order, at most two items a worker
        in flight. A process pool whose worker dies is broken for every item
        (``BrokenProcessPool`` ends the run), so ``on_failure`` is never called here:
        retrying and quarantining dead workers is the Ray engine's."""
        if self.workers == 1:
            for item in items:
                yield stage(item)
            return
        pool = self._executor()
        pending_items = iter(items)
        running = set()
        try:
            for item in pending_items:
                running.add(pool.submit(stage, item))
                if len(running) >= 2 * self.workers:
                    break
            while running:
                done, running = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
                    nxt = next(pending_items, None)
                    if nxt is not None:
                        running.add(pool.submit(stage, nxt))
        except BrokenProcessPool:
            self._pool = None  # a dead worker broke it: the next call starts a new pool
            raise
        finally:
            for future in running:  # a caller that stops early leaves nothing queued
                future.cancel()
