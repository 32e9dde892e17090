"""The Ray engine on a local Ray instance of 2 CPUs: the same dataset bytes as the local
engine, and a worker killed mid-run is retried (or, dying on every try, its log quarantined)."""

from __future__ import annotations

import hashlib
import os
import signal
import sys
from functools import partial
from pathlib import Path

import pytest
import ray

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.engine.ray import RayEngine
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
def test_ray_restores_the_same_bytes_as_the_local_engine(local_ray, tmp_path, case):
    inputs, config = CASES[case]
    restore(inputs(), load_config(config), tmp_path / "local", workers=2)
    restore(inputs(), load_config(config), tmp_path / "ray", engine=RayEngine())
    local, on_ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(local) > 3 and local.keys() == on_ray.keys()
    assert [k for k in local if local[k] != on_ray[k]] == []


def _dies(markers: str, always: str, stage, task):
    """Kill this worker the first time it gets a log (every time for the log named
    ``always``), as an out-of-memory kill would; otherwise run the stage."""
    marker = Path(markers) / hashlib.sha1(task.path.encode()).hexdigest()
    if Path(task.path).name == always or not marker.exists():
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
