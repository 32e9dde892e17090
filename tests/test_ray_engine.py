"""The Ray engine on a local Ray instance of 2 CPUs: the same dataset, audit and sample bytes
as the local engine, a worker killed mid-run is retried (or, dying on every try, its log
quarantined), tasks run in the driver's working directory, and a path a node does not see
fails the run before any item runs (clusters of real ``ray start`` nodes:
``tests/test_ray_cluster.py``)."""

from __future__ import annotations

import hashlib
import os
import signal
import sys
from functools import partial
from pathlib import Path

import pytest
import ray

from fierce_data.audit.checks import audit_dataset
from fierce_data.audit.report import write_report
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.engine import LocalEngine, Needing
from fierce_data.engine.ray import ClusterError, RayEngine
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .conftest import BRIDGE, ROOT, quarantine_of

# this module's stage wrappers travel by value: Ray's workers need not import the tests
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _files(root: Path) -> dict[str, bytes]:
    """Every file of a dataset but the work directory (per-input scratch, not output)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and ".work" not in p.relative_to(root).parts
    }


CASES = {
    "sample": (lambda: sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:8], SAMPLE_CONFIG),
    "bridge": (lambda: [BRIDGE], ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_ray_restores_audits_and_labels_the_same_bytes_as_the_local_engine(
    local_ray, tmp_path, case
):
    inputs, config = CASES[case]
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    restore(inputs(), load_config(config), local, workers=2)
    restore(inputs(), load_config(config), on_ray, engine=RayEngine())
    write_report(local, audit_dataset(local, engine=LocalEngine(2), parents_per_item=2))
    write_report(on_ray, audit_dataset(on_ray, engine=RayEngine(), parents_per_item=2))
    datasets = _files(local), _files(on_ray)
    assert len(datasets[0]) > 3 and datasets[0].keys() == datasets[1].keys()
    assert any(k.startswith("audit/") for k in datasets[0])
    assert [k for k in datasets[0] if datasets[0][k] != datasets[1][k]] == []
    label_dataset(local, tmp_path / "s-local", engine=LocalEngine(2), parents_per_item=2)
    label_dataset(local, tmp_path / "s-ray", engine=RayEngine(), parents_per_item=2)
    label_dataset(local, tmp_path / "s-one", parents_per_item=2)  # in process, nothing spooled
    samples = [_files(tmp_path / name) for name in ("s-local", "s-ray", "s-one")]
    assert any(k.endswith(".parquet") and "samples-" in k for k in samples[0])
    assert samples[0] == samples[1] == samples[2]
    assert not (tmp_path / "s-local" / ".work" / "spool").exists()


def _dies(markers: str, always: str, stage, task):
    """Kill this worker the first time it gets a work item (a log, or a numbered block of
    the label stage) and every time for the log named ``always``, as an out-of-memory kill
    would; otherwise run the stage."""
    name = task.path if hasattr(task, "path") else ",".join(task[1].block.parents)
    marker = Path(markers) / hashlib.sha1(name.encode()).hexdigest()
    if Path(name).name == always or not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return stage(task)


class DyingWorkers(RayEngine):
    """The Ray engine with every task's worker killed on its first try."""

    def __init__(self, markers: Path, always: str = ""):
        super().__init__(max_retries=2)
        self.markers, self.always = str(markers), always

    def map_unordered(self, stage, items, on_failure=None):
        dying = partial(_dies, self.markers, self.always, stage)
        return super().map_unordered(dying, items, on_failure)


def test_killed_workers_are_retried_and_a_log_that_always_kills_is_quarantined(local_ray, tmp_path):
    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:4]
    config = load_config(SAMPLE_CONFIG)
    restore(logs, config, tmp_path / "local")
    (tmp_path / "m1").mkdir()
    restore(logs, config, tmp_path / "retried", engine=DyingWorkers(tmp_path / "m1"))
    assert len(list((tmp_path / "m1").iterdir())) == 4  # every first try died
    local = _files(tmp_path / "local")
    assert _files(tmp_path / "retried") == local
    (tmp_path / "m2").mkdir()
    report = restore(
        logs, config, tmp_path / "lost", engine=DyingWorkers(tmp_path / "m2", logs[1].name)
    )
    assert report.quarantined == 1 and report.episodes == 3
    row = quarantine_of(tmp_path / "lost").row(0, named=True)
    assert logs[1].name in row["input_path"] and "worker died on every try" in row["reason"]
    # the label stage's blocks likewise: each first try killed, the same sample files
    (tmp_path / "m3").mkdir()
    dataset = tmp_path / "local"
    label_dataset(dataset, tmp_path / "s", parents_per_item=1)
    label_dataset(
        dataset, tmp_path / "s-retried", engine=DyingWorkers(tmp_path / "m3"), parents_per_item=1
    )
    assert len(list((tmp_path / "m3").iterdir())) == 4  # one block per parent, each killed once
    assert _files(tmp_path / "s-retried") == _files(tmp_path / "s")


def test_the_cli_restores_with_the_ray_engine(local_ray, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    logs = [str(p) for p in sorted(SAMPLE.iterdir()) if p.is_dir()][:2]
    args = [*logs, "--config", str(SAMPLE_CONFIG)]
    result = CliRunner().invoke(
        app, ["restore", *args, "--out", str(tmp_path / "ray"), "--engine", "ray"]
    )
    assert result.exit_code == 0, result.output
    restore([Path(p) for p in logs], load_config(SAMPLE_CONFIG), tmp_path / "local")
    assert _files(tmp_path / "ray") == _files(tmp_path / "local")
    for options, dataset in ((["--engine", "ray"], "ray"), ([], "local")):
        audited = CliRunner().invoke(app, ["audit", str(tmp_path / dataset), *options])
        assert audited.exit_code in (0, 1), audited.output  # 1: a severe finding
        samples = str(tmp_path / f"s-{dataset}")
        labelled = CliRunner().invoke(
            app, ["label", str(tmp_path / "local"), "--out", samples, *options]
        )
        assert labelled.exit_code == 0, labelled.output
    assert _files(tmp_path / "ray") == _files(tmp_path / "local")  # audit/ included
    assert _files(tmp_path / "s-ray") == _files(tmp_path / "s-local")
    wrong = CliRunner().invoke(
        app, ["restore", *args, "--out", str(tmp_path / "x"), "--ray-address", "auto"]
    )
    assert wrong.exit_code == 2 and "--ray-address needs --engine ray" in wrong.output
    label = ["label", str(tmp_path / "local"), "--out", str(tmp_path / "s")]
    wrong = CliRunner().invoke(app, [*label, "--ray-address", "auto"])
    assert wrong.exit_code == 2 and "--ray-address needs --engine ray" in wrong.output


def test_a_stages_own_error_is_raised_and_the_driver_pulls_items_as_tasks_finish(local_ray):
    with pytest.raises(ValueError, match="invalid literal"):
        list(RayEngine().map_unordered(int, ["7", "seven"]))
    pulled = []

    def items():
        for i in range(20):
            pulled.append(i)
            yield i

    results = RayEngine(max_in_flight=3).map_unordered(abs, items())
    first = next(results)
    assert len(pulled) == 3  # in flight: the bound, not the whole input
    assert sorted([first, *results]) == list(range(20))


def _read(name: str) -> str:
    return Path(name).read_text()


def test_tasks_run_in_the_drivers_directory_and_a_path_no_node_sees_fails_first(
    local_ray, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # Ray's workers started in another directory
    Path("here.txt").write_text("found")
    engine = RayEngine()
    assert list(engine.map_unordered(Needing.of(_read, ["here.txt"]), ["here.txt"])) == ["found"]
    pulled = []

    def items():
        pulled.append(1)
        yield "here.txt"

    missing = tmp_path / "nowhere"
    with pytest.raises(ClusterError, match=r"^node \S+ \([0-9a-f]{8}\) cannot see .*nowhere: "):
        list(engine.map_unordered(Needing.of(_read, ["here.txt", missing]), items()))
    assert pulled == [1]  # only the first item, pickled for the check; none ran
