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
