"""The audit's false-positive figure: severe findings over every clean episode at hand.

    python benchmarks/audit_false_positives.py [--reaching 40]

Restores and audits, each as its own dataset: the bundled MetaWorld sample (30 episodes),
``--reaching`` clean scripted reaching logs (seeds 0.., ROS 2 MCAP and ROS 1) with the clean
twins of the audit's ground-truth tests (a noise-free camera on a trembling arm, an arm that
never settles), the same logs restored as passive recordings (the config without its command)
and the Bridge fixture (25 real episodes). A severe finding on any of them is a false
positive, except where the data really has the defect: Bridge's ``image_3`` holds the
dataset's all-black placeholder frames (flagged ``blank_stream``), listed separately. Prints
episodes, episodes with a severe finding and the checks that fired, per set and in total, and
per set the warnings and info of the timing and camera checks (``TIMING_AND_CAMERA``) with the
range of the measured command lag: how close clean episodes come to a warning.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path
from statistics import median

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fierce_data.audit.checks import audit_dataset  # noqa: E402
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log  # noqa: E402
from fierce_data.source_config import SourceConfig, load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = ROOT / "tests" / "fixtures" / "rlds" / "bridge_dataset" / "1.0.0"
REACHING_CONFIG = ROOT / "manifests" / "sources" / "example_reaching.yaml"
KNOWN_DEFECTS = {("bridge", "camera_image_3", "blank_stream")}  # all-black placeholder frames
TIMING_AND_CAMERA = ("command_timing", "command_lags_state", "frozen_stream", "blank_stream")


def reaching_logs(directory: Path, count: int) -> list[Path]:
    directory.mkdir()
    logs = []
    for seed in range(count):
        fmt = "ros2_mcap" if seed % 2 else "ros1"
        logs.append(write_reaching_log(directory, f"clean-{seed}", fmt, ReachingEpisode(seed=seed)))
    twins = {
        "still": ReachingEpisode(
            seed=4, hold_s=2.0, camera_noise=0.0, command_noise=0.0, hold_tremor_rad=0.005
        ),
        "restless": ReachingEpisode(seed=4, duration_s=3.0, command_noise=0.3, hold_s=5.0),
        "long-hold": ReachingEpisode(seed=5, duration_s=2.0, hold_s=2.0),
    }
    for name, episode in twins.items():
        logs.append(write_reaching_log(directory, name, "ros2_mcap", episode))
    return logs


def passive(path: Path) -> SourceConfig:
    """The config without its command: the same logs restored as passive recordings."""
    data = yaml.safe_load(path.read_text())
    data.pop("command")
    data.get("gripper", {}).pop("command", None)
    return SourceConfig.model_validate(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reaching", type=int, default=40)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        reaching = reaching_logs(work / "reaching", args.reaching)
        sets = {
            "metaworld sample": ([SAMPLE], load_config(SAMPLE_CONFIG)),
            "reaching logs + twins": (reaching, load_config(REACHING_CONFIG)),
            "the same, passive": (reaching, passive(REACHING_CONFIG)),
            "bridge fixture": (
                [BRIDGE],
                load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"),
            ),
        }
        total_episodes = total_flagged = 0
        print(f"{'set':<24} {'episodes':>8} {'flagged':>8}  false positives by check")
        for name, (inputs, config) in sets.items():
            out = work / name.replace(" ", "-")
            report = restore(inputs, config, out)
            findings = audit_dataset(out)
            known = [f for f in findings if (f.source, f.field, f.check) in KNOWN_DEFECTS]
            false = [
                f
                for f in findings
                if f.severity == "severe" and (f.source, f.field, f.check) not in KNOWN_DEFECTS
            ]
            flagged = {f.parent_id for f in false}
            checks = Counter(f.check for f in false)
            total_episodes += report.episodes
            total_flagged += len(flagged)
            print(
                f"{name:<24} {report.episodes:>8} {len(flagged):>8}  "
                + (", ".join(f"{c} {n}" for c, n in sorted(checks.items())) or "-")
            )
            if known:
                kinds = sorted({f.check for f in known})
                print(f"{'':<24} (true findings: {len(known)} x {kinds})")
            print(f"{'':<24} {_timing_and_camera(findings)}")
        print(
            f"{'total':<24} {total_episodes:>8} {total_flagged:>8}  "
            f"false-positive rate {total_flagged / max(1, total_episodes):.1%}"
        )


def _timing_and_camera(findings: list) -> str:
    """Counts of the non-severe findings of TIMING_AND_CAMERA, and the measured lags."""
    counts = Counter(
        f"{f.check}/{f.severity}"
        for f in findings
        if f.check in TIMING_AND_CAMERA and f.severity != "severe"
    )
    lags = sorted(f.value for f in findings if f.check == "command_timing")
    text = ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) or "no timing or camera finding"
    if lags:
        text += f"; command lag {lags[0]:.0f} .. {lags[-1]:.0f} ms (median {median(lags):.0f})"
    return text


if __name__ == "__main__":
    main()
