"""Engines run a stage function over many independent work items.

A stage is a module-level, picklable function of one item (e.g. restore one log into a work
directory) with no shared state. An engine only decides *where* it runs: in this process, in a
local process pool (:class:`LocalEngine`), or as Ray tasks (:class:`fierce_data.engine.ray.
RayEngine`, the ``[ray]`` extra); no stage knows which. A driver whose items read or write
files hands the engine :class:`Needing` (the stage and those paths), so that an engine whose
workers may run on other machines can check that each of them sees the paths first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from itertools import islice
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


@dataclass(frozen=True)
class Needing:
    """``stage`` with the files and directories its work items read or write, as the driver
    names them (relative to its working directory or absolute): the Ray engine checks that
    every node sees each of them before it runs any item; the local engine, on this machine,
    has nothing to check. Calling it calls the stage."""

    stage: Callable
    paths: tuple[str, ...] = ()

    @classmethod
    def of(cls, stage: Callable, paths: Sequence[object]) -> Needing:
        return cls(stage, tuple(str(p) for p in paths))

    def __call__(self, item):
        return self.stage(item)


def needed_paths(stage: Callable) -> tuple[str, ...]:
    """The paths a :class:`Needing` stage names (none for a plain function)."""
    return stage.paths if isinstance(stage, Needing) else ()


@dataclass(frozen=True)
class _Numbered:
    """``stage`` of a numbered item, keeping its number (picklable, unlike a closure)."""

    stage: Callable

    def __call__(self, numbered: tuple[int, object]) -> tuple[int, object]:
        number, item = numbered
        return number, self.stage(item)


def map_ordered[Item, Result](
    engine: Engine | None,
    stage: Callable[[Item], Result],
    items: Iterable[Item],
    window: int = 64,
) -> Iterator[Result]:
    """``stage(item)`` for every item, in input order: in this process when ``engine`` is
    None, else on the engine ``window`` items at a time, so that at most ``window`` results
    wait for an earlier one (what a stage whose outputs are written in order needs: the
    label stage's shards). A :class:`Needing` stage's paths go with it to the engine."""
    if engine is None:
        yield from map(stage, items)
        return
    numbered, task = enumerate(items), Needing(_Numbered(stage), needed_paths(stage))
    while block := list(islice(numbered, window)):
        done = dict(engine.map_unordered(task, block))
        yield from (done[number] for number, _ in block)


__all__ = ["Engine", "LocalEngine", "Needing", "map_ordered", "needed_paths"]
