"""The local engine's workers never outlive the process that started them; ``map_ordered``
keeps the input order on any engine."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from .conftest import ROOT

DRIVER = """
import sys
from fierce_data.engine.local import LocalEngine
from tests.engine_stages import record_pid_and_sleep
print("started", flush=True)
list(LocalEngine(2).map_unordered(record_pid_and_sleep, [sys.argv[1]] * 4))
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited; only its entry is left for its parent to reap
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):  # it exited between the two looks
        return False


def test_workers_exit_when_the_driver_is_killed(tmp_path):
    driver = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE
    )
    assert driver.stdout.readline().strip() == b"started"
    deadline = time.monotonic() + 60
    while len(list(tmp_path.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    workers = [int(p.name) for p in tmp_path.iterdir()]
    assert len(workers) == 2 and all(_alive(pid) for pid in workers)
    driver.send_signal(signal.SIGKILL)
    driver.wait(timeout=10)
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in workers if _alive(pid)]


def test_map_ordered_yields_in_input_order_whatever_finishes_first():
    from fierce_data.engine import LocalEngine, map_ordered

    from .engine_stages import sleep_less_for_later

    engine = LocalEngine(2)
    finished = list(engine.map_unordered(sleep_less_for_later, range(6)))
    assert finished != sorted(finished)  # the pool completes later items first
    expected = [n * n for n in range(6)]
    assert list(map_ordered(engine, sleep_less_for_later, range(6), window=4)) == expected
    assert list(map_ordered(None, sleep_less_for_later, range(6))) == expected


def test_one_pool_serves_every_call_until_the_engine_is_closed():
    """map_ordered calls map_unordered once a window: starting a pool per window (each start
    paying the workers' imports) made the label stage slower with workers than without."""
    from fierce_data.engine import LocalEngine, map_ordered

    from .engine_stages import worker_pid

    with LocalEngine(2) as engine:
        first = set(map_ordered(engine, worker_pid, range(8), window=2))
        second = set(engine.map_unordered(worker_pid, range(8)))
        assert first == second and len(first) == 2 and os.getpid() not in first
    assert engine._pool is None
    # a closed engine starts a new pool when called again
    third = set(engine.map_unordered(worker_pid, range(8)))
    engine.close()
    assert not third & first
