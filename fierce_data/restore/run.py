"""``fierce restore``: logs in, a parent-split Parquet dataset out.

Two phases:

1. **restore** (parallel, resumable): the engine runs :func:`restore_input` on every log. It
   hashes the log, restores its episodes (:func:`restore_log`) and writes
   them to ``.work/`` with a ``record.json`` written last; a log whose record exists is skipped.
2. **write** (:func:`fierce_data.dataset.writer.write_dataset`): deduplicates, assigns splits and
   packs the work files into shards, quarantine and manifest.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from .. import __version__
from ..dataset.branches import read_branches
from ..dataset.output import check_target, exclusive
from ..dataset.schema import SCHEMA_VERSION
from ..dataset.shards import atomic_write_json, write_ipc_atomic
from ..dataset.split import SplitSpec
from ..dataset.writer import DatasetReport, InputRecord, write_dataset
from ..engine import Engine, LocalEngine, Needing
from ..errors import FierceError, describe_error
from ..ingest.array_streams import check_feature_keys
from ..ingest.lerobot import LeRobotDatasetDir, LeRobotError, dataset_root, is_lerobot_directory
from ..ingest.rlds import RldsDataset, RldsError, is_tfds_directory, missing_shard_error
from ..ingest.ros_log import LogError, discover_logs, hash_log, open_log
from ..ingest.ros_streams import check_field_paths, log_name
from ..paths import UnsafePathError
from ..source_config import SourceConfig
from .episodes import LogRestoration, quarantine_record, restore_ros_log, sidecar_of
from .synchronous import restore_lerobot_file, restore_rlds_shard

Progress = Callable[[str, int, int], None]


RESTORERS = {"rosbag": restore_ros_log, "rlds": restore_rlds_shard, "lerobot": restore_lerobot_file}


def restore_log(path: Path, config: SourceConfig, sha256: str) -> LogRestoration:
    """The restore stage of the config's format for one input."""
    return RESTORERS[config.format](path, config, sha256)


@dataclass(frozen=True)
class RestoreTask:
    path: str
    config: SourceConfig
    work_root: str


def restore_input(task: RestoreTask) -> InputRecord:
    """The restore stage for one log (pure apart from its own work directory)."""
    path = Path(task.path)
    if task.config.format == "rlds" and not path.exists():
        error = missing_shard_error(path, RldsDataset(path.parent).split_of(path))
        return InputRecord(str(path), "", [], [], [quarantine_record(path, "*", "ingest", error)])
    try:
        members = None
        if task.config.format == "lerobot":  # a data file and the declared cameras' videos
            cameras = [camera.topic for camera in task.config.cameras]
            members = LeRobotDatasetDir(dataset_root(path)).files_of(path, cameras)
        sha256, files = hash_log(path, members)
    except (OSError, LeRobotError) as err:
        error = LogError(path, f"cannot read: {err.strerror or err}")
        return InputRecord(str(path), "", [], [], [quarantine_record(path, "*", "ingest", error)])
    try:
        sidecar = sidecar_of(path, task.config)
    except UnsafePathError as err:  # the log's name formats the sidecar's path out of its folder
        error = quarantine_record(path, "*", "outcome", err)
        return InputRecord(str(path), sha256, [asdict(f) for f in files], [], [error])
    sidecars = [asdict(f) for f in hash_log(sidecar)[1]] if sidecar and sidecar.is_file() else []
    work = Path(task.work_root) / f"{log_name(path)}-{_work_key(path, sha256, sidecars)[:16]}"
    record_path = work / "record.json"
    for partial in work.glob(".*.tmp"):  # a killed run's (the run holds the output's lock)
        partial.unlink()
    if record_path.exists():
        try:
            return InputRecord.from_json(json.loads(record_path.read_text()), skipped=True)
        except (OSError, ValueError, KeyError, TypeError):
            pass  # a damaged work record: restore the input again
    try:
        result = restore_log(path, task.config, sha256)
    except Exception as err:  # noqa: BLE001 - one bad log must not end a run over millions
        result = LogRestoration(
            quarantine=[
                quarantine_record(
                    path, "*", "internal", RuntimeError(f"unexpected error: {describe_error(err)}")
                )
            ]
        )
    episodes = []
    for index, episode in enumerate(result.episodes):
        steps_file = work / f"episode-{index}.arrow"
        write_ipc_atomic(steps_file, episode.steps)
        episodes.append(
            {"row": episode.row, "steps_file": str(steps_file), "layout": episode.layout.to_dict()}
        )
    record = InputRecord(
        str(path), sha256, [asdict(f) for f in files], episodes, result.quarantine, sidecars
    )
    atomic_write_json(record_path, record.to_json())
    return record


def _work_key(path: Path, sha256: str, sidecars: list[dict]) -> str:
    """Everything besides the config (the work root's name) that determines what restoring
    an input gives: where it is (episode rows name it), its bytes, its outcome sidecar's
    bytes, and the schema and tool versions."""
    text = json.dumps(
        {
            "path": str(path),
            "sha256": sha256,
            "sidecars": [(s["path"], s["sha256"]) for s in sidecars],
            "schema": SCHEMA_VERSION,
            "tool": __version__,
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _dataset_roots(inputs: list[Path], is_root) -> list[Path]:
    """Inputs that are dataset roots, or the roots found below them."""
    roots = []
    for path in inputs:
        if is_root(path):
            roots.append(path)
        elif path.is_dir():
            roots += sorted(d for d in path.rglob("*") if d.is_dir() and is_root(d))
    return roots


class NoInputsError(FierceError, FileNotFoundError):
    """Nothing to restore where the inputs point."""


def discover_inputs(inputs: list[Path], fmt: str) -> tuple[list[Path], list[InputRecord]]:
    """The work items of a source format: logs for rosbag sources; every declared shard
    (present or missing) of the TFDS datasets under ``inputs`` for rlds; every data file of
    the LeRobot datasets under ``inputs`` for lerobot. A dataset root that cannot be opened
    is no work item but a record of its own, quarantined with the reason, and the others go
    on."""
    unreadable: list[InputRecord] = []
    if fmt == "rosbag":
        found = discover_logs(inputs)
        kinds = ".bag, ROS2 bag directories, .mcap"
    else:
        if fmt == "rlds":
            is_root, items = is_tfds_directory, lambda root: RldsDataset(root).shard_paths()
            kinds = "TFDS directories with dataset_info.json and features.json"
        else:
            is_root, items = is_lerobot_directory, lambda r: LeRobotDatasetDir(r).data_files()
            kinds = "LeRobot v2.0 / v2.1 / v3.0 dataset roots with meta/info.json"
        paths: set[Path] = set()
        for root in _dataset_roots(inputs, is_root):
            try:
                paths.update(items(root))
            except (RldsError, LeRobotError) as err:
                quarantine = [quarantine_record(root, "*", "ingest", err)]
                unreadable.append(InputRecord(str(root), "", [], [], quarantine))
        found = sorted(paths)
    if not found and not unreadable:
        hint = "".join(
            f"; {path} is {what}, and this config's format is {fmt} (use a config with "
            f"format: {other})"
            for path in inputs
            for other, what, is_root in _FORMATS
            if other != fmt and is_root(path)
        )
        raise NoInputsError(f"no inputs ({kinds}) found in {[str(p) for p in inputs]}{hint}")
    return found, unreadable


_FORMATS = (  # what a directory given to the wrong config may be instead
    ("lerobot", "a LeRobot dataset", is_lerobot_directory),
    ("rlds", "a TFDS / RLDS dataset", is_tfds_directory),
    ("rosbag", "a ROS2 bag", lambda path: (path / "metadata.yaml").exists()),
)


@dataclass
class RestoreReport(DatasetReport):
    skipped_inputs: int = 0


def restore(
    inputs: list[Path],
    config: SourceConfig,
    out: Path,
    *,
    workers: int = 1,
    split_spec: SplitSpec | None = None,
    engine: Engine | None = None,
    progress: Progress | None = None,
    branches: list[Path] = (),
    overwrite: bool = False,
) -> RestoreReport:
    """Restore every log found under ``inputs`` into the dataset directory ``out``, linking
    the same-state branch tables in ``branches`` to their parent steps. One run at a time
    writes into ``out`` (:func:`fierce_data.dataset.output.exclusive`), and never into a
    directory that holds something else (``overwrite``: a dataset of another source may be
    replaced)."""
    read_branches(list(branches))  # a bad branch file fails before any work is done
    check_target(out, "dataset", config.source, overwrite)
    logs, records = discover_inputs(inputs, config.format)  # nothing to do: nothing written
    check_config_paths(logs, config)
    with exclusive(out):
        stage = Needing.of(restore_input, [*inputs, out])  # what every worker must see
        return _restore(
            logs, records, config, out, stage, workers, split_spec, engine, progress, branches
        )


def check_config_paths(logs: list[Path], config: SourceConfig) -> None:
    """The config's field paths against the data before any input is restored or quarantined:
    a message field the first log that opens lacks, or a feature key a dataset lacks, fails
    the run (ConfigError) instead of quarantining every input."""
    if config.format != "rosbag":
        roots = {path.parent if config.format == "rlds" else dataset_root(path) for path in logs}
        for root in sorted(roots):
            try:
                if config.format == "rlds":
                    leaves = RldsDataset(root).leaves
                    keys = {leaf.key.removeprefix("steps/") for leaf in leaves if leaf.per_step}
                else:
                    keys = {*LeRobotDatasetDir(root).features, "task"}
            except (RldsError, LeRobotError):
                continue  # an unreadable dataset: the restore quarantines it
            check_feature_keys(config, keys, str(root))
        return
    for path in logs[:5]:
        try:
            with open_log(path, config.msg_definitions) as log:
                check_field_paths(log, config, "source config")
            return
        except LogError:
            continue  # a damaged log: the restore quarantines it; try the next


def worker_died(task: RestoreTask, error: Exception) -> InputRecord:
    """The record of a log whose worker process died on every try (an engine's retries spent):
    quarantined with the error, not lost."""
    path = Path(task.path)
    reason = RuntimeError(f"its worker died on every try: {describe_error(error)}")
    return InputRecord(str(path), "", [], [], [quarantine_record(path, "*", "internal", reason)])


def _restore(logs, records, config, out, stage, workers, split_spec, engine, progress, branches):
    """Restore ``logs`` with ``stage`` (:func:`restore_input`, with the paths its workers
    need) and write the dataset. A task names its log as the inputs did (what the records
    and the dataset say), relative or not, and its work directory by an absolute path."""
    engine = engine or LocalEngine(workers)
    work_root = out.absolute() / ".work" / config.digest()[:16]
    tasks = [RestoreTask(str(p), config, str(work_root)) for p in logs]
    records_of = engine.map_unordered(stage, tasks, on_failure=worker_died)
    for done, record in enumerate(records_of, 1):
        records.append(record)
        if progress:
            progress("restore", done, len(tasks))
    records.sort(key=lambda r: r.path)
    report = write_dataset(
        out,
        records,
        config,
        split_spec or SplitSpec(),
        progress=(lambda d, t: progress("write", d, t)) if progress else None,
        branch_paths=list(branches),
    )
    return RestoreReport(**asdict(report), skipped_inputs=sum(r.skipped for r in records))
