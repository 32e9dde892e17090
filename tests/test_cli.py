"""The command line: help, exit codes, manifest show, demo."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

from cli.console import EXIT_QUARANTINED, EXIT_USAGE
from cli.main import app
from fierce_data.demo import SAMPLE
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

from .conftest import EXAMPLE_CONFIG, ROOT

runner = CliRunner()


@pytest.mark.parametrize(
    "command",
    [
        [],
        ["restore"],
        ["manifest", "show"],
        ["split", "check"],
        ["demo"],
        ["audit"],
        ["export", "lerobot"],
        ["sim", "generate"],
        ["rl", "relabel"],
        ["rl", "refine"],
    ],
)
def test_every_command_has_help(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0
    assert "Usage" in result.output and len(result.output) > 200


@pytest.mark.parametrize("group", [[], ["export"], ["train"]])
def test_a_group_without_a_command_prints_its_help_and_exits_0(group):
    """Bare ``fierce`` (or a bare group) as a user types it: the help on stdout, nothing on
    stderr, exit 0."""
    fierce = os.path.join(os.path.dirname(sys.executable), "fierce")
    done = subprocess.run([fierce, *group], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Usage" in done.stdout and "Commands" in done.stdout and done.stderr == ""


def test_restore_exit_codes_and_manifest_show(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "good", "ros2_mcap", ReachingEpisode(seed=1, duration_s=1.5))
    out = tmp_path / "out"
    ok = runner.invoke(
        app, ["restore", str(logs), "--config", str(EXAMPLE_CONFIG), "--out", str(out)]
    )
    assert ok.exit_code == 0, ok.output
    shown = runner.invoke(app, ["manifest", "show", str(out), "--json"])
    assert json.loads(shown.output)["counts"]["episodes"] == 1
    human = runner.invoke(app, ["manifest", "show", str(out)])
    assert "steps-00000.parquet" in human.output and "scan_parquet" in human.output

    bad = logs / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    partial = runner.invoke(
        app, ["restore", str(logs), "--config", str(EXAMPLE_CONFIG), "--out", str(out)]
    )
    assert partial.exit_code == EXIT_QUARANTINED
    assert "broken.bag" in partial.output


def test_split_check_counts_one_of_each_in_the_singular(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "only", "ros2_mcap", ReachingEpisode(seed=1, duration_s=1.5))
    out = tmp_path / "out"
    restored = runner.invoke(app, ["restore", str(logs), "-c", str(EXAMPLE_CONFIG), "-o", str(out)])
    assert restored.exit_code == 0, restored.output
    checked = runner.invoke(app, ["split", "check", str(out)])
    assert checked.exit_code == 0, checked.output
    [split] = pl.read_parquet(out / "*" / "episodes.parquet")["split"].to_list()
    # the files: splits.parquet, and the split's episodes.parquet and one steps shard
    assert f"checked 1 parent in 3 files of 1 split ({split})" in checked.output, checked.output


def test_a_quarantined_input_that_gave_no_episode_is_named_as_the_whole_input(tmp_path):
    """A record about a whole input (``episode_key`` ``*`` in quarantine.parquet: no episode
    of it could be read) is listed as the whole input, not as an episode named ``*``."""
    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "good", "ros2_mcap", ReachingEpisode(seed=1, duration_s=1.5))
    (logs / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    out = tmp_path / "out"
    result = runner.invoke(app, ["restore", str(logs), "-c", str(EXAMPLE_CONFIG), "-o", str(out)])
    assert result.exit_code == EXIT_QUARANTINED, result.output
    [row] = pl.read_parquet(out / "quarantine.parquet").to_dicts()
    assert row["input_path"] == str(logs / "broken.bag") and row["episode_key"] == "*"
    [line] = [line for line in result.output.splitlines() if "broken.bag" in line]
    assert line.startswith(f"  {logs / 'broken.bag'} whole input (ingest): not a readable"), line
    assert "episode *" not in result.output


def test_bad_config_exits_2_and_names_the_key(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text(EXAMPLE_CONFIG.read_text().replace("horizon: 8", "horizon: -1"))
    result = runner.invoke(
        app, ["restore", str(tmp_path), "--config", str(config), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == EXIT_USAGE
    assert "horizon" in result.output


def test_demo_as_the_readme_says():
    """`make demo` from the repository root, exactly the README's first command."""
    out = ROOT / "fierce-demo"
    result = subprocess.run(["make", "demo"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    manifest = json.loads((out / "dataset" / "manifest.json").read_text())
    rollouts = yaml.safe_load((SAMPLE / "corpus.yaml").read_text())["spec"]["rollouts"]
    assert manifest["counts"]["episodes"] == rollouts and manifest["counts"]["quarantined"] == 0
    for words in (
        "episodes restored",
        "successes",
        "failures",
        "splits",
        "quarantined",
        "branch rows linked",
        "dataset: fierce-demo/dataset",
        "audit: 0 severe",
        "share of samples each loss may supervise",
        "why a loss is masked",
        "policy_round_mismatch",
        "samples: fierce-demo/samples",
    ):
        assert words in result.stdout, words
    assert (out / "dataset" / "audit" / "report.md").exists()
    samples = json.loads((out / "samples" / "manifest.json").read_text())
    assert samples["table"] == "samples" and samples["counts"]["preference_pairs"] > 0
    episodes = pl.read_parquet(out / "dataset" / "*" / "episodes.parquet")
    assert set(episodes["termination"]) == {"success", "failure", "deadline", "intervention"}
    assert (episodes.filter(pl.col("termination") == "failure")["outcome"] == 0).all()
    assert episodes.filter(pl.col("termination") == "intervention")["outcome"].is_null().all()


def test_demo_needs_no_simulator(tmp_path):
    """With metaworld and mujoco made unimportable, the demo still runs (and says it's current
    on a second run)."""
    blocked = tmp_path / "blocked"
    for name in ("metaworld", "mujoco"):
        (blocked / name).mkdir(parents=True)
        (blocked / name / "__init__.py").write_text(f"raise ImportError('no {name} here')\n")
    env = {**os.environ, "PYTHONPATH": str(blocked)}
    command = [sys.executable, "-m", "cli.main", "demo", "--out", str(tmp_path / "demo")]
    first = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stdout + first.stderr
    second = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    assert second.returncode == 0 and "already up to date" in second.stdout
