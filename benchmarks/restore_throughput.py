"""Restore throughput against plain rosbags iteration + deserialization of the same logs.

    python benchmarks/restore_throughput.py [--logs 12] [--seconds 10] [--repeats 5]

Records logs with the real writers (all three formats), then, in the same run and alternating:

* baseline: open every log with rosbags' AnyReader (the mcap reader for bare .mcap), iterate
  the topics the source config uses and deserialize every message; nothing else.
* restore:  ``fierce_data.restore.run.restore`` with one worker into a fresh directory (hash,
  ingest, align, encode, shard, manifest).

Prints steps/s and MB/s of both and their ratio (restore / baseline; 1.0 means restore costs no
more than reading the bags). Then peak RSS of a restore of 1x and 4x as many logs, each in its
own process: memory must not grow with the number of logs.

Profile (cProfile of one restore of 6 logs x 10 s, 2026-12-17): about two thirds of restore
was what the baseline does too - rosbags' generated deserializers (~40 %) and its message
iteration (~15 %) -, ~23 % was opening the logs (a typestore built from each log's embedded
definitions, and rosbags generating 13 (de)serializer functions per message type on first
use, per log), ~13 % picking the configured fields out of the deserialized messages;
alignment, encoding and writing the shards below 5 % together. Acted on (2026-12-18):

* logs that embed the same definitions share one typestore and its generated functions
  (``ros_log._bag_typestore``, built once per distinct set; digests still checked);
* messages are decoded field by field (``fierce_data.ingest.field_decoder``): only the paths
  the configured roles read become values, every other field is stepped over (a
  JointTrajectory's velocities, accelerations and efforts, a JointState's velocities and
  efforts).

Each repeat clears the typestore cache, so it measures what a fresh process pays. Measured
(3 runs alternating with the code before, medians of 5 repeats each): 0.67-0.70 -> 1.16-1.23
(median of runs 0.69 -> 1.19); peak RSS 4x / 1x 1.03-1.04. What is left (profile after):
rosbags' readers themselves (message iteration, ~0.23 s of 0.87 s profiled; the ROS 2
``metadata.yaml`` parsed by ruamel, ~25 ms a bag), the handlers (~0.16 s) and the decoders
(~0.14 s).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.ingest.ros_log import _bag_typestore, discover_logs, log_files  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log  # noqa: E402
from fierce_data.source_config import SourceConfig, load_config  # noqa: E402

CONFIG = ROOT / "manifests" / "sources" / "example_reaching.yaml"
FORMATS = ("ros1", "ros2_sqlite3", "ros2_mcap")


def record(directory: Path, count: int, seconds: float, first_seed: int = 0) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    return [
        write_reaching_log(
            directory,
            f"bench-{first_seed + i:04d}",
            FORMATS[i % 3],
            ReachingEpisode(
                seed=first_seed + i,
                duration_s=seconds,
                camera_hz=15.0,
                state_hz=100.0,
                image_size=160,
                hold_s=seconds,
            ),
        )
        for i in range(count)
    ]


def config_topics(config: SourceConfig) -> set[str]:
    topics = {c.topic for c in config.cameras} | {config.state.topic, config.command.topic}
    topics |= {s.topic for s in (config.gripper.command, config.gripper.state) if s}
    return topics | ({config.intervention_topic} if config.intervention_topic else set())


def baseline(logs: list[Path], topics: set[str]) -> int:
    """Iterate and deserialize every message of the configured topics; returns the count."""
    count = 0
    for log in logs:
        with AnyReader([log]) as reader:
            connections = [c for c in reader.connections if c.topic in topics]
            for connection, _, raw in reader.messages(connections=connections):
                reader.deserialize(raw, connection.msgtype)
                count += 1
    return count


def peak_rss_mb(logs_dir: Path, out: Path) -> float:
    """Peak RSS of a restore of every log under logs_dir, in a fresh process."""
    result = subprocess.run(
        [sys.executable, __file__, "--rss-child", str(logs_dir), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    return int(result.stdout.strip().splitlines()[-1]) / 1024


def rss_child(logs_dir: Path, out: Path) -> None:
    restore([logs_dir], load_config(CONFIG), out)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", type=int, default=12)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, help="Also write the figures here.")
    parser.add_argument("--rss-child", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rss_child:
        rss_child(*args.rss_child)
        return
    config = load_config(CONFIG)
    with tempfile.TemporaryDirectory(prefix="fierce-bench-") as tmp:
        work = Path(tmp)
        logs = record(work / "logs", args.logs, args.seconds)
        size = sum(f.stat().st_size for log in logs for f in log_files(log))
        topics = config_topics(config)
        wall = {"baseline": [], "restore": []}
        cpu = {"baseline": [], "restore": []}
        steps = 0
        for repeat in range(args.repeats):
            started, started_cpu = time.perf_counter(), time.process_time()
            messages = baseline(discover_logs([work / "logs"]), topics)
            wall["baseline"].append(time.perf_counter() - started)
            cpu["baseline"].append(time.process_time() - started_cpu)
            out = work / f"out-{repeat}"
            _bag_typestore.cache_clear()  # each repeat a fresh process's restore
            started, started_cpu = time.perf_counter(), time.process_time()
            report = restore([work / "logs"], config, out)
            wall["restore"].append(time.perf_counter() - started)
            cpu["restore"].append(time.process_time() - started_cpu)
            steps = report.steps
            shutil.rmtree(out)
        mb = size / 1e6
        print(
            f"{len(logs)} logs, {mb:.1f} MB, {messages} messages on the configured topics, "
            f"{steps} steps; {args.repeats} alternating repeats, medians"
        )
        for name, label in (
            ("baseline", "baseline (iterate + deserialize)"),
            ("restore", "restore (workers=1)"),
        ):
            t = statistics.median(wall[name])
            print(
                f"{label:34s} {t:.2f} s wall  {steps / t:8.0f} steps/s  {mb / t:6.1f} MB/s  "
                f"cpu {statistics.median(cpu[name]):.2f} s"
            )
        # a ratio per repeat (baseline and restore measured back to back), then the median
        ratio = statistics.median(
            b / r for b, r in zip(wall["baseline"], wall["restore"], strict=True)
        )
        cpu_ratio = statistics.median(
            b / r for b, r in zip(cpu["baseline"], cpu["restore"], strict=True)
        )
        print(f"ratio restore/baseline throughput: {ratio:.2f} wall, {cpu_ratio:.2f} cpu")

        record(work / "logs4", 3 * args.logs, args.seconds, first_seed=args.logs)
        for log in logs:
            target = work / "logs4" / log.name
            (shutil.copytree if log.is_dir() else shutil.copy)(log, target)
            sidecar = log.parent / f"{log.stem if not log.is_dir() else log.name}.outcome.yaml"
            shutil.copy(sidecar, work / "logs4" / sidecar.name)
        rss1 = peak_rss_mb(work / "logs", work / "rss1")
        rss4 = peak_rss_mb(work / "logs4", work / "rss4")
        print(
            f"peak RSS: {rss1:.0f} MB for {len(logs)} logs, {rss4:.0f} MB for "
            f"{4 * len(logs)} logs (ratio {rss4 / rss1:.2f})"
        )
        if args.json:
            args.json.write_text(
                json.dumps(
                    {
                        "logs": len(logs),
                        "megabytes": mb,
                        "steps": steps,
                        "wall_s": wall,
                        "cpu_s": cpu,
                        "ratio_wall": ratio,
                        "ratio_cpu": cpu_ratio,
                        "peak_rss_mb_1x": rss1,
                        "peak_rss_mb_4x": rss4,
                    },
                    indent=2,
                )
            )


if __name__ == "__main__":
    main()
