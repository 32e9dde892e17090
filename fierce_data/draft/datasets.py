"""Roles of a step-synchronous dataset's features (RLDS / TFDS, LeRobot), from its report.

* **cameras**: every image or video feature; the first (a scene camera before a wrist one) is
  required, the others not.
* **command**: the ``action`` feature (an RLDS dict action as ``topic: action`` with its
  sub-keys as ``fields``); never an observation.
* **state**: an observation feature named like a state (``observation.state``,
  ``observation/state``, then joint, proprio or pose features); where the dataset names its
  dimensions and one looks like the gripper, that dimension also becomes the gripper state.
* **task**: LeRobot's per-episode tasks; an RLDS text feature named like an instruction.

Bookkeeping features (``is_first``, ``reward``, ``timestamp``, ``frame_index``, ...), episode
metadata and embeddings are no role's.
"""

from __future__ import annotations

import dataclasses

from ..inspect.report import InputReport, StreamReport
from .evidence import (
    COMMAND_WORDS,
    GRIPPER_WORDS,
    STATE_WORDS,
    TASK_WORDS,
    WRIST_WORDS,
    is_gripper_name,
    words,
)
from .roles import Command, Gripper, Vector, hint_for

BOOKKEEPING = {
    "is_first", "is_last", "is_terminal", "reward", "discount", "timestamp", "frame_index",
    "episode_index", "index", "task_index",
}  # fmt: skip
SKIPPED_WORDS = {"embedding", "metadata", "language_embedding"}


class DatasetRoles:
    """The features a dataset's report offers for each role, best first."""

    def __init__(self, report: InputReport):
        self.report = report
        self.lerobot = report.kind == "lerobot"
        self.separator = "." if self.lerobot else "/"
        self.usable = [s for s in report.streams if not self._bookkeeping(s)]

    def _bookkeeping(self, stream: StreamReport) -> bool:
        last = stream.name.rsplit(self.separator, 1)[-1]
        return (
            last in BOOKKEEPING
            or bool(words(stream.name) & SKIPPED_WORDS)
            or "one value per episode" in stream.notes
        )

    def cameras(self) -> list[StreamReport]:
        frames = [s for s in self.usable if s.images]
        return sorted(frames, key=lambda s: (bool(words(s.name) & WRIST_WORDS), s.name))

    def _numeric(self) -> list[StreamReport]:
        return [s for s in self.usable if not s.images and not s.texts and s.fields]

    def commands(self) -> list[Command]:
        """The action feature (or the sub-keys of a dict action), then other features whose
        first word is a command word."""
        candidates = [
            s
            for s in self._numeric()
            if s.name.split(self.separator, 1)[0].lower() in COMMAND_WORDS
        ]
        top = {s.name.split(self.separator, 1)[0] for s in candidates}
        found = []
        for key in sorted(top, key=lambda k: (k != "action", k)):
            parts = [s for s in candidates if s.name.split(self.separator, 1)[0] == key]
            whole = next((s for s in parts if s.name == key), None)
            if whole is not None:
                found.append(self._command(whole, [], [whole]))
            else:
                subs = [s.name.split(self.separator, 1)[1] for s in parts]
                found.append(self._command(parts[0], subs, parts, topic=key))
        return found

    def _command(
        self, stream: StreamReport, subs: list[str], parts: list[StreamReport], topic: str = ""
    ) -> Command:
        value = stream.fields[0]
        command = Command(
            stream=stream,
            fields=subs,
            names=value.names if not subs else None,
            width=value.shape[0] if len(value.shape) == 1 and not subs else None,
            low=value.element_min if not subs else None,
            high=value.element_max if not subs else None,
            hint=hint_for("command", value.min, value.max),
            horizon=1,
            horizon_from="one command per step",
        )
        if topic:  # a dict action: its sub-keys are the fields
            command.stream = StreamReport(name=topic, type="dict", count=stream.count)
            command.stream.fields = [
                dataclasses.replace(s.fields[0], path=sub)
                for sub, s in zip(subs, parts, strict=True)
                if s.fields
            ]
            command.notes.append(f"the sub-keys of {topic}: delete those that are not commands")
        return command

    def states(self, command: Command | None) -> list[Vector]:
        used = {command.stream.name, *command.fields} if command else set()
        found = []
        for stream in self._numeric():
            if stream.name in used or stream.name.split(self.separator, 1)[0] in COMMAND_WORDS:
                continue
            if not words(stream.name) & STATE_WORDS or words(stream.name) & GRIPPER_WORDS:
                continue
            value = stream.fields[0]
            found.append(
                Vector(
                    stream=stream,
                    names=value.names,
                    width=value.shape[0] if len(value.shape) == 1 else None,
                    low=value.element_min,
                    high=value.element_max,
                )
            )

        def rank(v: Vector):
            last = v.stream.name.rsplit(self.separator, 1)[-1]
            return (last != "state", not words(last) & STATE_WORDS, v.stream.name)

        return sorted(found, key=rank)

    def grippers(self, state: Vector | None) -> list[Gripper]:
        """Gripper features, then a dimension of the state its names call the gripper's."""
        found = []
        for stream in self._numeric():
            action = stream.name.split(self.separator, 1)[0] in COMMAND_WORDS
            if words(stream.name) & GRIPPER_WORDS and not action:
                value = stream.fields[0]
                found.append(Gripper(stream, [], value.min, value.max))
        if state is not None and state.names:
            for i, name in enumerate(state.names):
                if is_gripper_name(name):
                    low = state.low[i] if state.low else None
                    high = state.high[i] if state.high else None
                    note = f"dimension {name} of {state.stream.name}"
                    found.append(Gripper(state.stream, [f"[{i}]"], low, high, note))
        return found

    def tasks(self) -> list[StreamReport]:
        return [s for s in self.usable if s.texts and words(s.name) & TASK_WORDS]
