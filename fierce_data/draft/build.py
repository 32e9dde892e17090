"""``fierce config draft``: a source config drafted from what ``fierce inspect`` finds.

:func:`draft_config` inspects the first input a path holds, gives every role of the source
config the topic or feature that fits it best (:mod:`.logs`, :mod:`.datasets`), writes what
else it saw as comments beside the choice, and a ``FILL-IN: ...`` placeholder for every
declaration the data cannot settle (:mod:`.roles`). The result is a :class:`Draft`: the YAML
text and the key paths of its placeholders, which ``parse_config`` refuses until they are
filled.
"""

from __future__ import annotations

import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..ingest.ros_streams import log_name
from ..ingest.sidecars import OutcomeError, read_sidecar, sidecar_path
from ..inspect import DEFAULT_SAMPLE, InputReport, find_inputs, inspect_input
from ..inspect.report import StreamReport
from ..source_config import placeholders
from .datasets import DatasetRoles
from .document import Section, fill_in, render
from .evidence import INTERVENTION_WORDS, OUTCOME_WORDS, also_seen, camera_name, describe
from .logs import LogRoles
from .roles import Command, add_command, add_gripper_stream, add_state, add_timing

SIDECARS = ("{stem}.outcome.yaml", "{stem}.outcome.json")  # looked for beside a log
UNUSED_SHOWN = 12
HEADER_WIDTH = 96


@dataclass
class Draft:
    """A drafted source config."""

    text: str  # the YAML document, with its comments
    input: Path  # the input it was drafted from
    inputs: int  # inputs the given path holds
    report: InputReport
    placeholders: list[str]  # key paths still to fill, in document order


def draft_config(path: Path, sample: int = DEFAULT_SAMPLE) -> Draft:
    """Draft a source config for the logs or dataset at ``path`` (an input, or a directory
    holding them: the first is inspected). Raises what ``fierce inspect`` raises for a path
    that holds no readable input."""
    found = find_inputs([path])
    first = found[0]
    report = inspect_input(first, sample)
    root, used = Section(), set()
    logs = report.episodes is None
    version = f" ({report.version})" if report.version else ""
    root.add("format", "rosbag" if logs else report.kind, f"{report.kind}{version}")
    root.add("source", *_source_name(path))
    root.add("robot", fill_in("the robot's name"))
    if logs:
        _draft_log(root, report, first, sample, used)
    else:
        _draft_dataset(root, report, used)
    text = render(root, _header(path, first, len(found), report), _unused(report, used))
    return Draft(text, first, len(found), report, placeholders(yaml.safe_load(text)))


# -- robot logs ----------------------------------------------------------------------------


def _draft_log(root: Section, report: InputReport, path: Path, sample: int, used: set) -> None:
    roles = LogRoles(report, path, sample)
    cameras, other_images = roles.cameras()
    commands = roles.commands()
    command = commands[0] if commands else None
    states = roles.states(command)
    state = states[0] if states else None
    finger_gripper = None
    if state is not None:
        state, finger_gripper = roles.with_finger_joints(state)
    names = _camera_names(cameras)
    clock = root.section("clock")
    if cameras:
        clock.add(
            "camera",
            names[0],
            f"one step per frame of {cameras[0].name}",
            [f"or another camera: {n}" for n in names[1:]] + ["or fps: F for a fixed grid"],
        )
    else:
        clock.add("fps", fill_in("steps per second of a fixed grid (no camera found)"))
    _horizon(root, command)
    sidecar = _sidecar(path)
    episode = root.section("episode")
    t_max = sorted({e.t_max_s for e in _episodes(sidecar) if e.t_max_s is not None})
    episode.add(
        "t_max_s",
        fill_in("the time limit T_max in seconds, or delete"),
        f"the outcome sidecar says t_max_s {', '.join(map(str, t_max))}" if t_max else "",
    )
    if cameras:
        root.add("cameras", _cameras(cameras, names, True, used), after=also_seen(other_images))
    else:
        root.add("cameras", [], "no sensor_msgs/Image or CompressedImage topic with frames")
    _state_and_command(
        root,
        (state, states, "a proprio state topic"),
        (command, commands, "no command topic found"),
        True,
        used,
    )
    _log_grippers(root, roles, command, finger_gripper, used)
    _log_task(root, roles, sidecar, used)
    _log_outcome(root, roles, path, sidecar, used)
    interventions = roles.events(INTERVENTION_WORDS)
    if interventions:
        first = interventions[0]
        root.add(
            "intervention_topic",
            first.name,
            f"{describe(first)}; any message there marks an external stop",
            also_seen(interventions[1:]),
        )
        used.add(first.name)


def _horizon(root: Section, command: Command | None) -> None:
    if command is None:
        root.add("horizon", 1, "no command: no chunks")
    elif command.horizon is not None and command.message == "trajectory":
        root.add("horizon", command.horizon, f"{command.stream.name}: {command.horizon_from}")
    elif command.message == "trajectory":
        root.add(
            "horizon",
            fill_in("the most points one chunk plans (chunk horizon H)"),
            command.horizon_from,
        )
    else:
        root.add(
            "horizon",
            1,
            "single commands, no chunks in the data (a controller that executes blocks "
            "open-loop: command.open_loop, period_ms and H here)",
        )


def _log_grippers(root, roles: LogRoles, command, finger_gripper, used: set) -> None:
    states = roles.grippers(commands=False)
    if finger_gripper is not None:  # after a gripper's own topic
        states.append(finger_gripper)
    gripper_commands = roles.grippers(commands=True) if command is not None else []
    if not states and not gripper_commands:
        return
    gripper = root.section("gripper")
    if gripper_commands:
        chosen = gripper_commands[0]
        add_gripper_stream(gripper, "command", chosen, True, gripper_commands[1:])
        used.add(chosen.stream.name)
    if states:
        chosen = states[0]
        others = [g for g in states[1:] if g.stream is not chosen.stream]
        add_gripper_stream(gripper, "state", chosen, True, others)
        used.add(chosen.stream.name)


def _log_task(root: Section, roles: LogRoles, sidecar, used: set) -> None:
    task = root.section("task")
    topics = roles.tasks()
    if topics:
        task.add("topic", topics[0].name, describe(topics[0]), also_seen(topics[1:]))
        task.add("field", "data")
        used.add(topics[0].name)
        return
    said = sorted({e.task for e in _episodes(sidecar) if e.task})
    task.add(
        "text",
        fill_in("the task instruction, or delete (none recorded)"),
        f"the outcome sidecar says task {said[0]!r}" if said else "no task topic found",
    )


def _log_outcome(root: Section, roles: LogRoles, path: Path, sidecar, used: set) -> None:
    outcome = root.section("outcome")
    if sidecar is not None:
        template, found, content = sidecar
        keys = ", ".join(k for k, v in content.model_dump().items() if v is not None)
        outcome.add("sidecar", template, f"found {found.name} beside the log ({keys})")
        return
    topics = roles.events(OUTCOME_WORDS)
    if topics:
        outcome.add("topic", topics[0].name, describe(topics[0]), also_seen(topics[1:]))
        outcome.add(
            "verified",
            fill_in("true | false: whether this topic's outcomes are independently verified"),
        )
        used.add(topics[0].name)
        return
    outcome.add(
        "sidecar",
        SIDECARS[0],
        f"none beside {path.name} yet: without one the outcomes stay unknown",
    )


def _sidecar(path: Path):
    """(template, file, content) of the outcome sidecar beside a log, or None."""
    for template in SIDECARS:
        where = sidecar_path(path, template)
        try:
            content = read_sidecar(where)
        except OutcomeError:
            continue
        if content is not None:
            return template, where, content
    return None


def _episodes(sidecar) -> list:
    if sidecar is None:
        return []
    content = sidecar[2]
    return list(content.episodes) if content.episodes else [content]


# -- datasets ------------------------------------------------------------------------------


def _draft_dataset(root: Section, report: InputReport, used: set) -> None:
    roles = DatasetRoles(report)
    cameras = roles.cameras()
    commands = roles.commands()
    command = commands[0] if commands else None
    states = roles.states(command)
    state = states[0] if states else None
    clock = root.section("clock")
    fps = report.episodes.fps if report.episodes else None
    if fps:
        clock.add("fps", fps, "the dataset's fps (meta/info.json); stamps come from timestamp")
    else:
        clock.add(
            "fps",
            fill_in("the control frequency in Hz (steps are stamped i / fps)"),
            "RLDS stores no step times",
        )
    root.add("horizon", 1, "one command per step, no chunks in the data")
    if cameras:
        root.add("cameras", _cameras(cameras, _camera_names(cameras), False, used))
    else:
        root.add("cameras", [], "no image or video feature")
    _state_and_command(
        root,
        (state, states, "the proprio state feature"),
        (command, commands, "no action feature"),
        False,
        used,
    )
    if command is not None:  # a dict action's sub-keys are features of their own
        used.update(f"{command.stream.name}/{f}" for f in command.fields)
    grippers = roles.grippers(state)
    if grippers:
        add_gripper_stream(root.section("gripper"), "state", grippers[0], False, grippers[1:])
        used.add(grippers[0].stream.name)
    task = root.section("task")
    if roles.lerobot and report.episodes and report.episodes.task_count:
        shown = "; ".join(repr(t) for t in report.episodes.tasks[:2])
        task.add("topic", "task", f"{report.episodes.task_count} tasks in the episodes: {shown}")
    elif topics := roles.tasks():
        task.add("topic", topics[0].name, describe(topics[0]), also_seen(topics[1:]))
        used.add(topics[0].name)
    else:
        task.add("text", fill_in("the task instruction, or delete (none recorded)"))
    outcome = root.section("outcome")
    outcome.add("sidecar", None, f"{report.kind} datasets verify no outcome: outcomes stay unknown")


# -- both ----------------------------------------------------------------------------------


def _state_and_command(root: Section, state_role, command_role, logs: bool, used: set) -> None:
    """The state and command sections, each (chosen, candidates, what is said when none was
    chosen) from its chosen stream with the other candidates as alternatives."""
    state, states, no_state = state_role
    command, commands, no_command = command_role
    if state is not None:
        add_state(root, state, states[1:], logs=logs)
        used.add(state.stream.name)
    else:
        root.add("state", fill_in(f"{no_state}: none was found"))
    if command is not None:
        add_command(root, command, commands[1:], logs=logs)
        used.add(command.stream.name)
    else:
        root.items[-1].after.append(
            f"{no_command}: a passive recording (no command or chunk columns)"
        )


def _cameras(cameras: list[StreamReport], names: list[str], logs: bool, used: set) -> list:
    """A section per camera; the first (the clock's, on logs) required, the others not."""
    entries = []
    for i, (stream, name) in enumerate(zip(cameras, names, strict=True)):
        camera = Section()
        camera.add("name", name)
        camera.add("topic", stream.name, describe(stream))
        if i:
            camera.add("required", False, "a step without this camera's frame stays valid")
        add_timing(camera, stream, logs)
        entries.append(camera)
        used.add(stream.name)
    return entries


def _camera_names(cameras: list[StreamReport]) -> list[str]:
    taken: set[str] = set()
    names = []
    for stream in cameras:
        name = camera_name(stream.name, taken)
        taken.add(name)
        names.append(name)
    return names


def _source_name(path: Path) -> tuple[str, str]:
    """The source's name from the input's: a directory's name, a file's stem, a TFDS
    version directory's parent."""
    name = path.resolve().name if path.is_dir() else log_name(path)
    if re.fullmatch(r"[0-9.]+", name):
        name = path.resolve().parent.name
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.")
    if not name:
        return fill_in("a name for this source ([A-Za-z0-9_.-])"), ""
    return name, "from the input's name: the name every episode of this source is recorded with"


def _header(path: Path, first: Path, count: int, report: InputReport) -> list[str]:
    held = "" if count == 1 else f", the first of {count} inputs under {path}"
    size = (
        f"{len(report.streams)} topics, {report.messages} messages"
        if report.episodes is None
        else f"{report.episodes.count} episodes, {len(report.streams)} features"
    )
    text = (
        f"Source config drafted by `fierce config draft` from {first} ({report.kind}: {size}"
        f"{held}). Each role got the topic or feature that fits it by type, field names, "
        "shapes and rates; the comments say what was seen, `also seen:` the other candidates. "
        f"Every '{fill_in('...')}' value is a declaration the data cannot settle (units, "
        "command space, frames, gripper conventions, staleness limits): replace it with a "
        "value, or delete the key where its text says so. `fierce restore` refuses this file "
        "while one is left. Keys: docs/restore.md; the draft: docs/config-draft.md."
    )
    lines = textwrap.wrap(text, HEADER_WIDTH, break_on_hyphens=False, break_long_words=False)
    return lines + [f"problem: {p}" for p in report.problems]


def _unused(report: InputReport, used: set) -> list[str]:
    rest = [s for s in report.streams if s.name not in used]
    if not rest:
        return []
    shown = [f"  {s.name} ({describe(s)})" for s in rest[:UNUSED_SHOWN]]
    if len(rest) > UNUSED_SHOWN:
        shown.append(f"  and {len(rest) - UNUSED_SHOWN} more (fierce inspect lists them)")
    return ["not given a role:", *shown]
