"""Stage functions for engine tests (importable by worker processes)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def record_pid_and_sleep(directory: str) -> int:
    """Write this worker's pid into ``directory`` and sleep far longer than a test runs."""
    (Path(directory) / str(os.getpid())).touch()
    time.sleep(120)
    return os.getpid()


def sleep_less_for_later(number: int) -> int:
    """Later items finish first: item n sleeps (5 - n) / 10 s."""
    time.sleep(max(0, 5 - number) / 10)
    return number * number


def worker_pid(number: int) -> int:
    """The pid of the process that ran item ``number`` (after a short sleep, so that both
    workers of a pool get items)."""
    time.sleep(0.05)
    return os.getpid()
