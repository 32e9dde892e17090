"""The Ray engine against clusters of real ``ray start`` processes (:mod:`tests.ray_cluster`):
the CLI runs in a process of its own from the project's root with relative paths, as a user
runs it, and its outputs are compared file by file with the local engine's."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import ray

from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .ray_cluster import RayNodes, group_alive
from .test_ray_engine import _files

ROOT = Path(__file__).resolve().parent.parent
LOGS = [f"data/sample/metaworld_peg_insert_side/rollout-{i:03d}" for i in range(4)]
CONFIG = "manifests/sources/metaworld_peg_insert_side.yaml"
RESTORE = ["restore", *LOGS, "--config", CONFIG, "--engine", "ray"]


@pytest.fixture
def nodes():
    """A cluster with no node yet; every node it started is gone after the test."""
    with RayNodes() as cluster:
        yield cluster
    assert cluster.running() == []


def fierce(nodes: RayNodes, *args: str) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of the real CLI, run from the project's root in a process
    group of its own with the cluster's RAY_TMPDIR. The group must be empty once it has
    exited: the Ray instance it may have started (GCS, raylet) is in it, and Ray's worker
    processes, in groups of their own, exit with their raylet or job."""
    run = subprocess.Popen(
        [sys.executable, "-m", "cli.main", *args],
        cwd=ROOT,
        env=nodes.env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = run.communicate(timeout=300)
    finally:
        left = group_alive(run.pid)
        if left:
            os.killpg(run.pid, signal.SIGKILL)
    assert not left, f"fierce {args[0]} left processes behind"
    return run.returncode, out, err


def ray_line(err: str) -> str:
    """The one line the CLI prints about what Ray it runs on."""
    (line,) = [line for line in err.splitlines() if line.startswith("ray: ")]
    return line


def test_without_an_address_ray_is_its_own_and_with_one_it_joins_the_cluster(
    nodes, tmp_path, monkeypatch
):
    address = nodes.start_head(cpus=2)
    monkeypatch.chdir(ROOT)  # the local engine's dataset, from the same relative paths
    restore([Path(p) for p in LOGS], load_config(Path(CONFIG)), tmp_path / "local")
    local = _files(tmp_path / "local")
    assert any(name.endswith("episodes.parquet") for name in local)

    # another Ray runs here and its record says so: the default starts its own all the same
    code, _, err = fierce(nodes, *RESTORE, "--out", str(tmp_path / "own"), "--workers", "2")
    assert code == 0, err
    assert ray_line(err) == "ray: a local instance of 2 CPUs"
    assert _files(tmp_path / "own") == local

    code, _, err = fierce(
        nodes, *RESTORE, "--out", str(tmp_path / "joined"), "--ray-address", address
    )
    assert code == 0, err
    assert ray_line(err) == f"ray: the cluster at {address}, 2 CPUs on 1 node"
    assert _files(tmp_path / "joined") == local  # relative inputs found in the workers

    # the head dies: its record stays behind, and the default does not follow it
    nodes.stop(remove=False)
    assert nodes.running() == []
    assert (nodes.root / "ray" / "ray_current_cluster").read_text().strip() == address
    code, _, err = fierce(nodes, *RESTORE, "--out", str(tmp_path / "stale"), "--workers", "2")
    assert code == 0, err
    assert ray_line(err) == "ray: a local instance of 2 CPUs"
    assert _files(tmp_path / "stale") == local
    # joining the dead head is one line at once, not minutes of Ray's retries
    code, _, err = fierce(
        nodes, *RESTORE, "--out", str(tmp_path / "dead"), "--ray-address", address
    )
    assert code == 2
    assert err.strip().splitlines() == [
        f"error: nothing answers at {address} (Connection refused): is the cluster's head "
        "running (ray start --head --port PORT)?"
    ]


def bare_environment(where: Path) -> Path:
    """A virtual environment with nothing but the driver's Ray (same Python, same version),
    made by uv (from its cache once it holds the wheels); its bin directory."""
    uv = shutil.which("uv") or str(ROOT / ".venv-tools" / "bin" / "uv")
    subprocess.run([uv, "venv", "-q", "--python", sys.executable, str(where)], check=True)
    python = str(where / "bin" / "python")
    install = [uv, "pip", "install", "-q", "--python", python, f"ray=={ray.__version__}"]
    subprocess.run(install, check=True)
    return where / "bin"


def test_a_node_that_cannot_import_the_stage_is_refused_before_any_input(nodes, tmp_path):
    address = nodes.start_head(cpus=1)
    bare = bare_environment(nodes.root / "bare")
    nodes.add_node(cpus=1, bin_dir=bare)
    out = tmp_path / "out"
    code, _, err = fierce(nodes, *RESTORE, "--out", str(out), "--ray-address", address)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert lines[0] == f"ray: the cluster at {address}, 2 CPUs on 2 nodes"
    host = address.rpartition(":")[0]
    (error,) = lines[1:]  # one node named (the head can import it), in one line
    node = rf"node {re.escape(host)} \([0-9a-f]{{8}}\)"
    hint = re.escape("start every node from an environment made from the project's uv.lock")
    found = re.fullmatch(rf"error: {node} cannot import (\w+): {hint} .*", error)
    assert found, error
    module = found.group(1)  # a dependency this interpreter has and the bare one lacks
    has = [sys.executable, "-c", f"import {module}"]
    assert subprocess.run(has).returncode == 0
    assert subprocess.run([str(bare / "python"), *has[1:]], capture_output=True).returncode == 1
    assert not (out / "quarantine.parquet").exists() and not (out / "manifest.json").exists()


@pytest.mark.slow
def test_restore_audit_and_label_on_a_two_node_cluster_give_the_local_engines_files(
    nodes, tmp_path
):
    address = nodes.start_head(cpus=1)
    nodes.add_node(cpus=1)
    runs = {"local": ["--engine", "local", "--workers", "2"]}
    runs["cluster"] = ["--engine", "ray", "--ray-address", address]
    for name, engine in runs.items():
        dataset = str(tmp_path / name)
        code, _, err = fierce(
            nodes, "restore", *LOGS, "--config", CONFIG, "--out", dataset, *engine
        )
        assert code == 0, err
        code, _, err = fierce(nodes, "audit", dataset, *engine)
        assert code in (0, 1), err  # 1: a severe finding
    assert ray_line(err) == f"ray: the cluster at {address}, 2 CPUs on 2 nodes"
    local = _files(tmp_path / "local")
    assert any(name.startswith("audit/") for name in local)
    assert _files(tmp_path / "cluster") == local
    # the samples' manifest names the dataset they were cut from: the same one for both
    for name, engine in runs.items():
        samples = str(tmp_path / f"samples-{name}")
        code, _, err = fierce(nodes, "label", str(tmp_path / "local"), "--out", samples, *engine)
        assert code == 0, err
    assert ray_line(err) == f"ray: the cluster at {address}, 2 CPUs on 2 nodes"
    samples = [_files(tmp_path / f"samples-{name}") for name in runs]
    assert any("samples-" in name for name in samples[0]) and samples[0] == samples[1]
