"""``fierce inspect``: which inputs a path holds, and the report of each.

An input is a ROS 1 ``.bag``, a ROS 2 bag directory (``metadata.yaml``), a bare ``.mcap``, a
TFDS directory (``dataset_info.json`` and ``features.json``) or a LeRobot root
(``meta/info.json``); any other directory is searched for them, as ``fierce restore`` searches
its inputs. A ``.db3`` or ``.mcap`` inside a ROS 2 bag means the whole bag.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import FierceError
from ..ingest.lerobot import is_lerobot_directory
from ..ingest.rlds import is_tfds_directory
from ..ingest.ros_log import LOG_SUFFIXES, discover_logs
from .lerobot import inspect_lerobot
from .report import InputReport
from .rlds import inspect_rlds
from .ros import inspect_log

DEFAULT_SAMPLE = 20  # messages decoded per topic: the first N and N spread over the log
KINDS = (
    "a ROS 1 .bag, a ROS 2 bag directory (metadata.yaml), a .mcap file, a TFDS directory "
    "(dataset_info.json, features.json) or a LeRobot root (meta/info.json)"
)


class InspectError(FierceError, ValueError):
    """A path that holds nothing ``inspect`` reads; the message names it."""


def _is_dataset(path: Path) -> bool:
    return is_tfds_directory(path) or is_lerobot_directory(path)


def _is_input(path: Path) -> bool:
    if path.is_dir():
        return _is_dataset(path) or (path / "metadata.yaml").exists()
    return path.is_file()


def find_inputs(paths: list[Path]) -> list[Path]:
    """The inputs ``paths`` name or hold, in order, each once (InspectError where a path
    holds none)."""
    found: list[Path] = []
    for path in paths:
        if not path.exists():
            raise InspectError(f"{path}: does not exist")
        if path.is_file() and path.suffix in (".db3", ".mcap"):
            path = path.parent if (path.parent / "metadata.yaml").exists() else path
        if _is_input(path):
            held = [path]
        else:
            roots = sorted(d for d in path.rglob("*") if d.is_dir() and _is_dataset(d))
            logs = [
                log
                for log in discover_logs([path])
                if not any(root in log.parents for root in roots)
            ]
            held = sorted([*roots, *logs])
            if not held:
                raise InspectError(f"{path}: holds no robot log or dataset ({KINDS})")
        found += [p for p in held if p not in found]
    return found


def inspect_input(path: Path, sample: int = DEFAULT_SAMPLE) -> InputReport:
    """The report of one input (see :func:`find_inputs`). Raises the reader's error (a
    FierceError naming the file) for an input that cannot be read, InspectError for a file
    that is no kind of input."""
    if sample < 1:
        raise InspectError(f"sample size {sample}: at least one message per topic")
    if is_tfds_directory(path):
        return inspect_rlds(path, sample)
    if is_lerobot_directory(path):
        return inspect_lerobot(path, sample)
    if path.suffix in LOG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").exists()):
        return inspect_log(path, sample)
    raise InspectError(f"{path}: not a log or dataset fierce reads ({KINDS})")
