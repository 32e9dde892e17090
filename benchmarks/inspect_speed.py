"""``fierce inspect`` on a large ROS 2 MCAP bag against a full read of every message.

    python benchmarks/inspect_speed.py [--size-mb 1000] [--repeats 3] [--sample 20] [--tmp DIR]
                                       [--record]

Records one ROS 2 bag (MCAP storage) of about ``--size-mb`` MB with the real rosbags writer
(``fierce_data.sim.log_writer.LogWriter``) in a temporary directory outside the repository,
deleted afterwards: a raw 640x480 rgb8 camera at 30 Hz (most of the bytes), joint states at
500 Hz, an IMU at 200 Hz, a gripper width at 50 Hz and a trajectory command at 10 Hz. Then, in
the same run and alternating, ``--repeats`` times each:

* baseline: rosbags' ``AnyReader`` iterates every message of the bag and deserializes it;
* inspect:  ``fierce_data.inspect.inspect_input`` on the bag (counts and rates from the MCAP
  message indexes, ``--sample`` messages per topic at the start and spread over the log).

Both start from a fresh type store each repeat. Prints the median seconds of each and their
ratio (baseline / inspect: how many times faster inspect is); ``--record`` writes them to
``docs/results/inspect_speed.json`` (rendered into docs/results.md). The bag was just written, so
both read it from the page cache; on a cold disk the baseline reads every byte and inspect
only its indexes and a few chunks, so the ratio is larger there.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.ingest import ros_log  # noqa: E402
from fierce_data.inspect import inspect_input  # noqa: E402
from fierce_data.sim.log_writer import LogWriter  # noqa: E402

WIDTH, HEIGHT, CAMERA_HZ = 640, 480, 30
JOINTS = [f"joint_{i}" for i in range(7)]
SMALL = {  # topic: (type, rate in Hz)
    "/joint_states": ("sensor_msgs/msg/JointState", 500),
    "/imu": ("sensor_msgs/msg/Imu", 200),
    "/gripper/width": ("std_msgs/msg/Float64", 50),
    "/arm/command": ("trajectory_msgs/msg/JointTrajectory", 10),
}
START = 1_700_000_000_000_000_000


def write_bag(path: Path, size_mb: float) -> dict[str, int]:
    """A bag of about ``size_mb`` MB; returns the messages written per topic."""
    seconds = size_mb * 1e6 / (WIDTH * HEIGHT * 3 * CAMERA_HZ)
    counts: dict[str, int] = {}
    base = np.add.outer(np.arange(HEIGHT), np.arange(WIDTH)).astype(np.uint8)
    with LogWriter(path, "ros2_mcap") as log:
        log.topic("/camera/color/image_raw", "sensor_msgs/msg/Image")
        for topic, (msgtype, _) in SMALL.items():
            log.topic(topic, msgtype)
        events = [(0.0, "/camera/color/image_raw", CAMERA_HZ)]
        events += [(0.0, topic, hz) for topic, (_, hz) in SMALL.items()]
        rng = np.random.default_rng(0)
        while events:
            events.sort()
            t, topic, hz = events.pop(0)
            if t > seconds:
                continue
            stamp = START + int(t * 1e9)
            log.write(topic, stamp + int(rng.integers(0, 2_000_000)), _message(log, topic, t, base))
            counts[topic] = counts.get(topic, 0) + 1
            events.append((t + 1.0 / hz, topic, hz))
    return counts


def _message(log: LogWriter, topic: str, t: float, base: np.ndarray):
    header = log.header(START + int(t * 1e9), "base_link")
    if topic == "/camera/color/image_raw":
        frame = np.repeat((base + np.uint8(int(t * 30) % 256))[:, :, None], 3, axis=2)
        return log.types("sensor_msgs/msg/Image")(
            header=header,
            height=HEIGHT,
            width=WIDTH,
            encoding="rgb8",
            is_bigendian=0,
            step=WIDTH * 3,
            data=frame.ravel(),
        )
    angles = np.sin(t + np.arange(len(JOINTS)))
    if topic == "/joint_states":
        return log.types("sensor_msgs/msg/JointState")(
            header=header,
            name=JOINTS,
            position=angles,
            velocity=np.cos(t + np.arange(len(JOINTS))),
            effort=np.zeros(len(JOINTS)),
        )
    if topic == "/imu":
        vector = log.types("geometry_msgs/msg/Vector3")
        return log.types("sensor_msgs/msg/Imu")(
            header=header,
            orientation=log.types("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=vector(x=0.1, y=0.0, z=float(np.sin(t))),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vector(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9),
        )
    if topic == "/gripper/width":
        return log.types("std_msgs/msg/Float64")(data=0.04 + 0.04 * float(np.sin(t)))
    point = log.types("trajectory_msgs/msg/JointTrajectoryPoint")
    return log.types("trajectory_msgs/msg/JointTrajectory")(
        header=header,
        joint_names=JOINTS,
        points=[
            point(
                positions=angles + 0.01 * k,
                velocities=np.zeros(0),
                accelerations=np.zeros(0),
                effort=np.zeros(0),
                time_from_start=log.duration(k * 20_000_000),
            )
            for k in range(8)
        ],
    )


def full_read(path: Path) -> int:
    """Every message read and deserialized by rosbags; returns how many."""
    count = 0
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size-mb", type=float, default=1000.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sample", type=int, default=20)
    parser.add_argument("--tmp", type=Path, default=None, help="where the bag is written")
    parser.add_argument("--record", action="store_true", help="write docs/results/inspect_speed")
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="fierce-inspect-bench-", dir=args.tmp))
    try:
        bag = workdir / "large"
        began = time.perf_counter()
        written = write_bag(bag, args.size_mb)
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(
            f"wrote {size / 1e6:.0f} MB, {sum(written.values())} messages in "
            f"{time.perf_counter() - began:.1f} s: {bag}"
        )
        baseline, inspect = [], []
        for _ in range(args.repeats):
            ros_log._bag_typestore.cache_clear()
            began = time.perf_counter()
            read = full_read(bag)
            baseline.append(time.perf_counter() - began)
            assert read == sum(written.values()), (read, written)
            ros_log._bag_typestore.cache_clear()
            began = time.perf_counter()
            report = inspect_input(bag, args.sample)
            inspect.append(time.perf_counter() - began)
            counts = {s.name: s.count for s in report.streams}
            assert counts == written, (counts, written)
        full, quick = statistics.median(baseline), statistics.median(inspect)
        sampled = sum(s.sampled for s in report.streams)
        print(f"baseline (rosbags, every message deserialized): {full:.3f} s (median)")
        print(f"inspect (sample {args.sample}, {sampled} messages decoded): {quick:.3f} s")
        print(f"ratio baseline / inspect: {full / quick:.1f}x")
        if args.record:
            from benchmarks.results_tables import write_result

            write_result(
                "inspect_speed",
                "`fierce inspect` on a large ROS 2 MCAP bag against a full read",
                f"benchmarks/inspect_speed.py --size-mb {args.size_mb:g} --repeats "
                f"{args.repeats} --sample {args.sample} --record",
                ["bag", "messages", "read", "seconds (median)", "ratio"],
                [
                    [f"{size / 1e6:.0f} MB", sum(written.values()), what, f"{t:.3f}", ratio]
                    for what, t, ratio in (
                        ("rosbags, every message deserialized", full, "1.0x"),
                        (f"inspect ({sampled} messages decoded)", quick, f"{full / quick:.1f}x"),
                    )
                ],
                f"Median of {args.repeats} alternating repeats, each from a fresh type store; "
                "the bag was just written, so both read it from the page cache.",
            )
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
