"""Engines run a stage function over many independent work items.

A stage is a module-level, picklable function of one item (e.g. restore one log into a work
directory) with no shared state. An engine only decides *where* it runs: in this process, in a
local process pool (:class:`LocalEngine`), or as Ray tasks (:class:`fierce_data.engine.ray.
RayEngine`, the ``[ray]`` extra); no stage knows which.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Protocol, TypeVar

from .local import LocalEngine

Item = TypeVar("Item")
Result = TypeVar("Result")


class Engine(Protocol):
    def map_unordered(
        self,
        stage: Callable[[Item], Result],
        items: Iterable[Item],
        on_failure: Callable[[Item, Exception], Result] | None = None,
    ) -> Iterator[Result]:
        """Yield ``stage(item)`` for every item, in completion order; where the engine can
        tell that an item's worker died on every try, ``on_failure(item, error)`` in its
        place (None: the error ends the run)."""
        ...


__all__ = ["Engine", "LocalEngine"]
