"""Step-synchronous datasets (RLDS, LeRobot) as streams, so they go through the same
alignment, chunk and shard code as robot logs.

``topic`` names a per-step feature (``observation/state`` in RLDS, ``observation.state`` in
LeRobot); ``fields`` are sub-keys of a dict feature (``world_vector``: the feature
``action/world_vector``) or slices of an array (``"[0:6]"``, ``"[6]"``,
``"world_vector[0:2]"``), concatenated in order. Stamps come from the dataset: ``i / fps`` for
RLDS, the ``timestamp`` column for LeRobot.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np

from ..source_config import ConfigError, SourceConfig, StreamConfig
from .ros_streams import Stream
from .sidecars import SidecarEpisode

_FIELD = re.compile(r"^(?P<key>[A-Za-z0-9_/.]*)(?:\[(?P<a>-?\d*)(?::(?P<b>-?\d*))?\])?$")

ErrorFactory = Callable[[str, str], Exception]  # (message, key) -> exception to raise


def _matrix(steps: dict, topic: str, fields: list[str], error: ErrorFactory) -> np.ndarray:
    parts = []
    for field in fields or [""]:
        match = _FIELD.match(field)
        if not match:
            raise error(f"malformed field {field!r}", topic)
        key = "/".join(k for k in (topic, match["key"]) if k)
        if key not in steps:
            raise error(f"no step feature {key!r} (have {sorted(steps)})", key)
        array = np.asarray(steps[key])
        if array.dtype == object:
            raise error("not a numeric feature", key)
        array = array.reshape(len(array), -1).astype(np.float64)
        if match["a"] is not None:
            a = int(match["a"]) if match["a"] else None
            if match["b"] is None:  # a single index
                array = array[:, [a]]
            else:
                array = array[:, a : int(match["b"]) if match["b"] else None]
        parts.append(array)
    return np.concatenate(parts, axis=1)


def check_feature_keys(config: SourceConfig, features: set[str], where: str) -> None:
    """Every feature key the config reads must be one of the dataset's ``features`` (its
    per-step keys): a key it lacks is the config's error (ConfigError naming the config key
    and listing the features), not a fault of every episode."""
    needed = [(f"cameras[{i}].topic", c.topic) for i, c in enumerate(config.cameras) if c.required]
    for key, stream in (
        ("state", config.state),
        ("command", config.command),
        ("gripper.command", config.gripper.command),
        ("gripper.state", config.gripper.state),
    ):
        if stream is None:
            continue
        for i, path in enumerate(stream.fields or [""]):
            match = _FIELD.match(path)
            name = f"{key}.fields[{i}]" if stream.fields else f"{key}.topic"
            if match is None:
                raise ConfigError(f"source config: {name}: malformed field {path!r}")
            needed.append((name, "/".join(k for k in (stream.topic, match["key"]) if k)))
    for name, feature in needed:
        if feature not in features:
            raise ConfigError(
                f"source config: {name}: {where} has no feature {feature!r}; its features are "
                f"{sorted(features)}"
            )


def _vector_stream(
    role: str,
    steps: dict,
    stream: StreamConfig,
    stamps: np.ndarray,
    names: list[str] | None,
    error: ErrorFactory,
    kind: str,
) -> Stream:
    matrix = _matrix(steps, stream.topic, stream.fields, error)
    if names is not None and len(names) != matrix.shape[1]:
        raise error(f"{len(names)} names declared for {matrix.shape[1]} values", stream.topic)
    names = (
        list(names)
        if names is not None
        else [f"{stream.topic}[{i}]" for i in range(matrix.shape[1])]
    )
    return Stream(role, stream.topic, kind, "receive", stamps, list(matrix), names)


def array_streams(
    steps: dict,
    stamps: np.ndarray,
    config: SourceConfig,
    frames: Callable[[str], list | None],
    error: ErrorFactory,
    kind: str,
    feature_names: dict[str, list[str] | None] | None = None,
) -> dict[str, Stream]:
    """The configured roles of one episode. ``steps`` maps feature keys to per-step arrays
    (or texts); ``frames(key)`` gives a camera's frames as CompressedFrame / RawImage values,
    or None if the dataset lacks that camera. ``feature_names`` (LeRobot's per-feature
    ``names``) name the state and command dimensions a config does not name, where the
    whole feature is read."""

    def names(stream) -> list[str] | None:
        if stream.names is not None or stream.fields or not feature_names:
            return stream.names
        return feature_names.get(stream.topic)

    streams: dict[str, Stream] = {}
    for camera in config.cameras:
        values = frames(camera.topic)
        if values is None:
            if camera.required:
                raise error("camera feature missing", camera.topic)
            continue
        role = f"camera:{camera.name}"
        streams[role] = Stream(role, camera.topic, kind, "receive", stamps, values)
    streams["state"] = _vector_stream(
        "state", steps, config.state, stamps, names(config.state), error, kind
    )
    if config.command is not None:  # absent: a passive recording
        streams["command"] = _vector_stream(
            "command", steps, config.command, stamps, names(config.command), error, kind
        )
    for role in ("gripper_command", "gripper_state"):
        gripper = getattr(config.gripper, role.removeprefix("gripper_"))
        if gripper is not None:
            vector = _vector_stream(role, steps, gripper, stamps, None, error, kind)
            if len(vector.names) != 1:
                raise error(f"expected one gripper value, got {len(vector.names)}", gripper.topic)
            vector.values = [float(v[0]) for v in vector.values]
            streams[role] = vector
    if config.task.topic is not None and config.task.topic in steps:
        texts = [_text(t) for t in steps[config.task.topic]]
        streams["task"] = Stream("task", config.task.topic, kind, "receive", stamps, texts)
    return streams


def _text(value: object) -> str:
    """A text feature, or an instruction stored as zero-padded Unicode code points (Language
    Table keeps int32[512])."""
    if isinstance(value, np.ndarray):
        return "".join(chr(int(c)) for c in value.ravel() if c)
    return str(value)


def rlds_outcome(is_last: np.ndarray | None) -> SidecarEpisode:
    """What an RLDS episode says about its end: a final step without ``is_last`` means the
    episode was cut (truncation); nothing in RLDS verifies success."""
    cut = is_last is not None and len(is_last) and not bool(is_last[-1])
    return SidecarEpisode(termination="truncation" if cut else None)
