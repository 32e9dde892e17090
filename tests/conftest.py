"""Shared test helpers. Every log a test reads is written by the real rosbags writers."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import polars as pl
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from fierce_data.hashing import sha256_file
from fierce_data.source_config import SourceConfig, parse_config

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_CONFIG = ROOT / "manifests" / "sources" / "example_reaching.yaml"
FIXTURES = ROOT / "tests" / "fixtures"  # real files recorded elsewhere (README.md there)
BRIDGE = FIXTURES / "rlds" / "bridge_dataset" / "1.0.0"


def example_config_dict() -> dict:
    return yaml.safe_load(EXAMPLE_CONFIG.read_text())


def config_with(changes: dict | None = None, drop: tuple[str, ...] = ()) -> SourceConfig:
    """The example config with nested keys replaced (``{"command.max_age_ms": 50}``) or
    removed (``drop=("gripper",)``)."""
    data = copy.deepcopy(example_config_dict())
    for dotted, value in (changes or {}).items():
        *parents, last = dotted.split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = value
    for dotted in drop:
        *parents, last = dotted.split(".")
        node = data
        for key in parents:
            node = node[key]
        node.pop(last)
    return parse_config(data, "test config")


def restamp(directory: Path) -> Path:
    """Record the current size and sha256 of every file the manifest of ``directory`` lists:
    a copy whose files a test rewrote on purpose, signed as if fierce had written them."""
    manifest_path = directory / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for entry in manifest["files"]:
        path = directory / entry["path"]
        entry["bytes"], entry["sha256"] = path.stat().st_size, sha256_file(path)
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return directory


def rewrite_with_mcap_writer(source, target) -> None:
    """The same messages written by the mcap package's own writer, which stores chunk CRCs
    (rosbags' writer leaves them 0, which means "not computed"); chunks uncompressed so that
    a message's bytes can be found in the file."""
    with source.open("rb") as inp, target.open("wb") as out:
        reader = make_reader(inp)
        summary = reader.get_summary()
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="test")
        schema_ids = {
            s.id: writer.register_schema(s.name, s.encoding, s.data)
            for s in summary.schemas.values()
        }
        channel_ids = {
            c.id: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id])
            for c in summary.channels.values()
        }
        for _schema, channel, message in reader.iter_messages():
            writer.add_message(
                channel_ids[channel.id], message.log_time, message.data, message.publish_time
            )
        writer.finish()


def has_reason(reasons: pl.Series, code: str) -> pl.Series:
    """Per sample: whether ``code`` is among the reasons of a ``reason_<loss>`` column (which
    holds every reason that masked the loss, ``code;code``)."""
    return reasons.str.split(";").list.contains(code).fill_null(False)


def steps_of(dataset: Path) -> pl.DataFrame:
    return pl.read_parquet(dataset / "*" / "steps-*.parquet").sort("parent_id", "step")


def episodes_of(dataset: Path) -> pl.DataFrame:
    return pl.read_parquet(dataset / "*" / "episodes.parquet").sort("parent_id")


def quarantine_of(dataset: Path) -> pl.DataFrame:
    return pl.read_parquet(dataset / "quarantine.parquet")


@pytest.fixture
def example_config() -> SourceConfig:
    return config_with()


@pytest.fixture(scope="session")
def restored_sample(tmp_path_factory) -> Path:
    """The bundled MetaWorld sample restored once for the Robometer and matching tests."""
    from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
    from fierce_data.restore.run import restore
    from fierce_data.source_config import load_config

    out = tmp_path_factory.mktemp("robometer-sample") / "dataset"
    restore([SAMPLE], load_config(SAMPLE_CONFIG), out, workers=2)
    return out


@pytest.fixture(scope="session")
def scored_sample(tmp_path_factory) -> tuple[Path, Path, Path]:
    """The demo's labelled sample and two evaluator snapshots trained on it for one epoch with
    different seeds (the relabel, specialist and refinement tests score with them)."""
    from fierce_data.demo import run_demo
    from fierce_train.evaluator.config import TrainConfig
    from fierce_train.evaluator.stages import model_config_for, train_general

    root = tmp_path_factory.mktemp("scored-sample")
    samples = run_demo(root / "demo").samples
    snapshots = []
    for seed in (0, 1):
        out = root / f"snapshot-{seed}"
        config = model_config_for(samples, image_size=32)
        train_general(samples, out, TrainConfig(epochs=1, seed=seed), config)
        snapshots.append(out)
    return samples, *snapshots


@pytest.fixture(scope="session")
def sample_parents(restored_sample) -> list:
    """The restored sample's parents with their decoded corner-camera frames, sorted by id."""
    from .robometer_corpus import parent_videos

    videos = parent_videos(restored_sample, "corner")
    return [videos[k] for k in sorted(videos)]


@pytest.fixture(scope="session")
def audited_sample(tmp_path_factory) -> Path:
    """The bundled sample restored with its same-state branches and audited, as the label
    stage reads it (tests copy it before changing it)."""
    from fierce_data.audit.checks import audit_dataset
    from fierce_data.audit.report import write_report
    from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
    from fierce_data.restore.run import restore
    from fierce_data.source_config import load_config

    out = tmp_path_factory.mktemp("audited-sample") / "dataset"
    restore(
        [SAMPLE], load_config(SAMPLE_CONFIG), out, workers=2, branches=[SAMPLE / "branches.parquet"]
    )
    write_report(out, audit_dataset(out))
    return out


def check_proprio_inputs(windows: pl.DataFrame, dataset: Path) -> tuple[int, int]:
    """Assert that every window's ``window_states`` are the parent's step states (followed by
    its gripper state where the steps have one, none where that is unknown) at its
    ``window_steps`` and its ``past_commands`` the parent's commands of the H steps before its
    anchor (oldest first, zero rows in front; null without a command column). Returns
    (windows checked, windows with a full H of past commands)."""
    steps = steps_of(dataset)
    has_command = "command" in steps.columns
    grip = "gripper_state" in steps.columns
    columns = ["parent_id", "step", "state", *(["gripper_state"] if grip else [])]
    state = {
        (p, s): v if not grip else None if v is None or g[0] is None else [*v, g[0]]
        for p, s, v, *g in steps.select(columns).iter_rows()
    }
    command = (
        {(p, s): v for p, s, v in steps.select("parent_id", "step", "command").iter_rows()}
        if has_command
        else {}
    )
    horizon = dict(episodes_of(dataset).select("parent_id", "horizon").iter_rows())
    full = 0
    for row in windows.iter_rows(named=True):
        p, t = row["parent_id"], row["anchor_step"]
        expected = [None if s is None else state[(p, s)] for s in row["window_steps"]]
        assert row["window_states"] == expected, row["sample_id"]
        if not has_command:
            assert row["past_commands"] is None and row["past_commands_length"] is None
            continue
        h = horizon[p]
        before = [command[(p, s)] for s in range(max(0, t - h), t)]
        assert row["past_commands_length"] == len(before), row["sample_id"]
        assert row["past_commands"][h - len(before) :] == before, row["sample_id"]
        assert all(not any(c) for c in row["past_commands"][: h - len(before)])
        full += len(before) == h
    return windows.height, full


@pytest.fixture(scope="session")
def local_ray():
    """A local Ray instance of 2 CPUs (the [ray] extra), shared by the tests that need one."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
