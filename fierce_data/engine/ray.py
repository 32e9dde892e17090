"""The Ray engine: each work item a Ray task, on a local Ray instance or a cluster.

The stages are the module-level functions the local engine runs. Results come back in
completion order, as with the local engine; callers sort what they commit, so outputs do not
depend on the engine (tested byte for byte).

* **Where**: without an address the engine starts a Ray instance of its own on this machine
  (``ray.init(address="local")``: any other Ray here, or a record of one that died, is left
  alone); with ``auto`` or ``HOST:PORT`` it joins that cluster and ships this package to its
  nodes (Ray's ``py_modules``). Every node needs the package's dependencies installed (an
  environment made from the project's ``uv.lock``) and the run's files on storage it mounts
  at the same path.
* **Paths**: every task runs in the driver's working directory (where its node has that
  directory), so a relative path means on a worker what it means to the driver, and what the
  outputs record is what the user gave.
* **Before the first item** of a stage, one probe task pinned to each alive node with CPUs
  (:func:`fierce_data.engine.probe.node_lacks`) checks that the node sees the paths the
  stage's :class:`~fierce_data.engine.Needing` names and imports the modules unpickling the
  stage and its first item needs; a node that lacks one fails the run with one
  :class:`ClusterError` naming the node and the path or module, before any item runs.
* **Backpressure**: at most ``max_in_flight`` tasks are submitted at a time (twice the
  cluster's CPUs by default); the driver holds only their small results until it has yielded
  them, and pulls items from the input iterator as tasks finish.
* **Failures**: a task whose worker process dies (killed, out of memory, a crashing native
  library) is retried by Ray, ``max_retries`` times. An item whose worker dies on every try is
  handed to ``on_failure(item, error)``, whose result is yielded in its place (restore
  quarantines the log), so a run over millions of logs finishes; without ``on_failure`` the
  error ends the run. An exception the stage itself raises is its answer, not retried, and is
  raised in the driver as the local engine would.
"""

from __future__ import annotations

import hashlib
import os
import socket
import time
from collections.abc import Callable, Iterable, Iterator
from itertools import chain
from logging import WARNING
from typing import TypeVar

from ..errors import FierceError
from . import needed_paths, probe

Item = TypeVar("Item")
Result = TypeVar("Result")
_NOTHING = object()


class ClusterError(FierceError, RuntimeError):
    """A Ray cluster this run cannot use: nothing answers at its address, or a node lacks a
    path or a module the stage needs (the message names the node)."""


def _call[T, R](cwd: str, stage: Callable[[T], R], item: T) -> R:
    """The task every item runs as: ``stage(item)`` in the driver's working directory
    ``cwd`` where this node has it (a Ray worker runs one task at a time), else in the
    worker's own."""
    here = os.getcwd()
    moved = cwd != here and os.path.isdir(cwd)
    if moved:
        os.chdir(cwd)
    try:
        return stage(item)
    finally:
        if moved:
            os.chdir(here)


def _ray():
    try:
        import ray
    except ImportError as err:
        raise RuntimeError(f"the Ray engine needs the [ray] extra: {err}") from None
    ray.cloudpickle.register_pickle_by_value(probe)  # answers where this package is missing
    return ray


def _check_reachable(address: str, timeout: float = 10.0) -> None:
    """Fail at once (ClusterError) when nothing accepts a connection at ``HOST:PORT``: Ray
    itself retries a dead address for minutes. ``auto`` is left to Ray's lookup."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise ClusterError(
            f"nothing answers at {address} ({err.strerror or err}): is the cluster's head "
            "running (ray start --head --port PORT)?"
        ) from None


def _count(number: float, noun: str) -> str:
    number = int(number)
    return f"{number} {noun}" if number == 1 else f"{number} {noun}s"


class RayEngine:
    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        max_in_flight: int | None = None,
        max_retries: int = 3,
        on_connect: Callable[[str], None] | None = None,
        probe_timeout: float = 300.0,
    ):
        """``address``: None starts a local Ray instance of ``num_cpus`` CPUs (all by
        default), ``auto`` or ``HOST:PORT`` joins a running cluster; a Ray this process
        already initialized is used as it is. ``on_connect`` is called once, when the engine
        first connects, with what it runs on ("a local instance of 2 CPUs", "the cluster at
        HOST:PORT, 4 CPUs on 2 nodes")."""
        if max_in_flight is not None and max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
        self.address, self.num_cpus = address, num_cpus
        self.max_in_flight, self.max_retries = max_in_flight, max_retries
        self.on_connect, self.probe_timeout = on_connect, probe_timeout
        self._connected = False
        self._checked: set[str] = set()  # stages (and their paths) every node has passed

    def _connect(self):
        ray = _ray()
        if self._connected and ray.is_initialized():
            return ray
        self._checked.clear()
        started = not ray.is_initialized()
        if started:
            self._init(ray)
        cpus = ray.cluster_resources().get("CPU", 0)
        if started and self.address is None:
            what = f"a local instance of {_count(cpus, 'CPU')}"
        else:
            nodes = sum(1 for node in ray.nodes() if node["Alive"])
            where = ray.get_runtime_context().gcs_address
            what = f"the cluster at {where}, {_count(cpus, 'CPU')} on {_count(nodes, 'node')}"
        self._connected = True
        if self.on_connect:
            self.on_connect(what)
        return ray

    def _init(self, ray) -> None:
        # Ray's own info lines stay quiet: ``on_connect`` says what the engine runs on
        options = {"include_dashboard": False, "log_to_driver": False, "logging_level": WARNING}
        if self.address is None:
            ray.init(address="local", num_cpus=self.num_cpus, **options)
            return
        import fierce_data

        _check_reachable(self.address)
        # this package travels with the job; its dependencies must be on every node already
        shipped = {"py_modules": [fierce_data], "excludes": ["__pycache__", "*.pyc"]}
        try:
            ray.init(address=self.address, runtime_env=shipped, **options)
        except (ConnectionError, ValueError, RuntimeError) as err:
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ClusterError(f"cannot join the Ray cluster at {self.address}: {reason}") from None

    def _check_nodes(self, ray, stage: Callable, first: object) -> None:
        """Run :func:`~fierce_data.engine.probe.node_lacks` on every alive node with CPUs
        (once per stage and paths); raise ClusterError naming the first node that lacks
        something, and how many others do."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        paths = sorted({os.path.abspath(p) for p in needed_paths(stage)})
        payloads = [ray.cloudpickle.dumps(stage)]
        key = hashlib.sha256(payloads[0] + "\0".join(paths).encode()).hexdigest()
        if key in self._checked:
            return
        payloads.append(ray.cloudpickle.dumps(first))
        check = ray.remote(num_cpus=0, max_retries=0)(probe.node_lacks)
        nodes = [n for n in ray.nodes() if n["Alive"] and n["Resources"].get("CPU", 0) > 0]
        answers = {
            check.options(
                scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)
            ).remote(paths, payloads): node
            for node in nodes
        }
        deadline = time.monotonic() + self.probe_timeout
        problems = []
        for ref, node in answers.items():
            try:
                lack = ray.get(ref, timeout=max(1.0, deadline - time.monotonic()))
            except ray.exceptions.GetTimeoutError:
                lack = f"did not answer the check within {self.probe_timeout:.0f} s"
            except ray.exceptions.RayError as err:  # e.g. its runtime environment failed
                lack = f"cannot run the check: {str(err).strip().splitlines()[0]}"
            if lack is not None:
                problems.append((f"node {node['NodeManagerAddress']} ({node['NodeID'][:8]})", lack))
        if problems:
            (name, lack), others = problems[0], len(problems) - 1
            more = f" (and {_count(others, 'other node')})" if others else ""
            hint = next((h for start, h in _HINTS.items() if lack.startswith(start)), "")
            raise ClusterError(f"{name} {lack}{more}{hint}")
        self._checked.add(key)

    def map_unordered(
        self,
        stage: Callable[[Item], Result],
        items: Iterable[Item],
        on_failure: Callable[[Item, Exception], Result] | None = None,
    ) -> Iterator[Result]:
        ray = self._connect()
        pending = iter(items)
        first = next(pending, _NOTHING)
        if first is _NOTHING:
            return
        self._check_nodes(ray, stage, first)
        pending = chain([first], pending)
        limit = self.max_in_flight or max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        task = ray.remote(max_retries=self.max_retries, retry_exceptions=False)(_call)
        cwd = os.getcwd()
        stage_ref = ray.put(stage)  # shipped once, not with every task
        running: dict = {}  # ObjectRef -> its item
        for item in pending:
            running[task.remote(cwd, stage_ref, item)] = item
            if len(running) >= limit:
                break
        while running:
            (ref,), _ = ray.wait(list(running), num_returns=1)
            item = running.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as err:  # the stage raised: its own error
                raise err.as_instanceof_cause() from None
            except ray.exceptions.RayError as err:  # its worker died on every try
                if on_failure is None:
                    raise
                result = on_failure(item, err)
            yield result
            for item in pending:  # one more, if any
                running[task.remote(cwd, stage_ref, item)] = item
                break


_HINTS = {  # what to do about what a node lacks, after the line that says so
    "cannot see": ": every path a run reads or writes must be on storage every node mounts at "
    "the same path (docs/engines.md)",
    "cannot import": ": start every node from an environment made from the project's uv.lock "
    "(uv sync --extra ray, then .venv/bin/ray start; docs/engines.md)",
}
