"""The local engine: the calling process for one worker, a process pool for more.

Workers never outlive the run: each watches the process that started the pool and exits the
moment it is gone (``kill -9`` included), so no orphan keeps working on a dead run's files.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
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

    def map_unordered(
        self,
        stage: Callable[[Item], Result],
        items: Iterable[Item],
        on_failure: Callable[[Item, Exception], Result] | None = None,
    ) -> Iterator[Result]:
        """``stage(item)`` for every item, in completion order. A process pool whose worker
        dies is broken for every item (``BrokenProcessPool`` ends the run), so ``on_failure``
        is never called here: retrying and quarantining dead workers is the Ray engine's."""
        if self.workers == 1:
            for item in items:
                yield stage(item)
            return
        # forkserver: workers start clean (no copied threads or locks from the caller) and
        # memory stays bounded by what one work item needs.
        context = multiprocessing.get_context("forkserver")
        pending_items = iter(items)
        with ProcessPoolExecutor(
            self.workers, mp_context=context, initializer=_watch_parent, initargs=(os.getpid(),)
        ) as pool:
            running = set()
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
