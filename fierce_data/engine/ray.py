"""The Ray engine: each work item a Ray task, on a local Ray instance or a cluster.

The stages are the module-level functions the local engine runs; every node needs this
package installed (a task carries only the function's reference and its item) and, for stages
that write work files, the same filesystem at the same paths. Results come back in completion
order, as with the local engine; callers sort what they commit, so outputs do not depend on
the engine (tested byte for byte).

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

from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")


def _call[T, R](stage: Callable[[T], R], item: T) -> R:
    """The task every item runs as (``stage`` may be any picklable callable: a function, a
    ``functools.partial``)."""
    return stage(item)


def _ray():
    try:
        import ray
    except ImportError as err:
        raise RuntimeError(f"the Ray engine needs the [ray] extra: {err}") from None
    return ray


class RayEngine:
    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        max_in_flight: int | None = None,
        max_retries: int = 3,
    ):
        """``address``: None starts a local Ray instance (``num_cpus`` CPUs; all by default),
        ``auto`` or ``HOST:PORT`` joins a running cluster; a Ray this process already
        initialized is used as it is."""
        if max_in_flight is not None and max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
        self.address, self.num_cpus = address, num_cpus
        self.max_in_flight, self.max_retries = max_in_flight, max_retries

    def _connect(self):
        ray = _ray()
        if not ray.is_initialized():
            ray.init(
                address=self.address,
                num_cpus=self.num_cpus if self.address is None else None,
                include_dashboard=False,
                log_to_driver=False,
            )
        return ray

    def map_unordered(
        self,
        stage: Callable[[Item], Result],
        items: Iterable[Item],
        on_failure: Callable[[Item, Exception], Result] | None = None,
    ) -> Iterator[Result]:
        ray = self._connect()
        limit = self.max_in_flight or max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        task = ray.remote(max_retries=self.max_retries, retry_exceptions=False)(_call)
        stage_ref = ray.put(stage)  # shipped once, not with every task
        pending = iter(items)
        running: dict = {}  # ObjectRef -> its item
        for item in pending:
            running[task.remote(stage_ref, item)] = item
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
                running[task.remote(stage_ref, item)] = item
                break
