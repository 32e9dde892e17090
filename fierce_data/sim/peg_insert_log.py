"""A peg-insert rollout written as a real robot's log (:func:`write_rollout`), a ROS2 MCAP bag
with rosbags' writer (:mod:`.log_writer`), and its outcome sidecar.

**The log** is laid out like a real robot's: a JPEG ``CompressedImage`` camera at 10 Hz, the
end-effector pose (``PoseStamped``) and gripper opening (``JointState``) at 40 Hz with header
jitter, the chunk topic, every command as sent (``Float32MultiArray`` on ``/robot/command``,
at its own log time), ``/operator/intervention`` for external stops, and an outcome sidecar.
A control step's stamp (:func:`step_stamp`) is its control time after a fixed wall-clock
origin (:data:`EPOCH_NS`).

**The sidecar** says what a real robot's would (the outcome, whether it was verified, the
termination, T_max, the policy and round, the task) and, under ``sim_reward``, MetaWorld's
shaped reward after each executed command, one per control step from step 0
(:data:`SIM_REWARD_DIGITS` significant digits): a simulator diagnostic for benchmark
conditions whose answer is known (:mod:`fierce_train.rl.oracle`), which restore and label never
read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from .log_writer import LogWriter
from .peg_insert import CONTROL_DT_NS, MAX_STEPS, CorpusSpec, Rollout

CHUNK_TYPE = "fierce_msgs/msg/ActionChunk"
CHUNK_MSG = """std_msgs/Header header
string[] names
float32 period
float32[] data
"""
ACTION_NAMES = ["dx", "dy", "dz", "grip"]
TOPICS = {
    "camera": "/camera/corner/image/compressed",
    "ee_pose": "/robot/ee_pose",
    "gripper": "/robot/gripper_state",
    "chunk": "/policy/action_chunk",
    "command": "/robot/command",
    "intervention": "/operator/intervention",
}
EPOCH_NS = 1_750_000_000_000_000_000  # wall-clock origin of the recorded logs
SIM_REWARD_DIGITS = 6  # significant digits of the sidecar's sim_reward


def step_stamp(step: int) -> int:
    return EPOCH_NS + step * CONTROL_DT_NS


def write_rollout(directory: Path, rollout: Rollout, spec: CorpusSpec, verified: bool) -> Path:
    """Write the rollout as a ROS2 MCAP bag and its outcome sidecar."""
    rng = np.random.default_rng([spec.seed, rollout.task_index, 7])
    path = directory / rollout.name
    events: list[tuple[int, str, object]] = []
    with LogWriter(path, "ros2_mcap", {CHUNK_TYPE: CHUNK_MSG}) as log:
        types = log.types
        for key, msgtype in [
            ("camera", "sensor_msgs/msg/CompressedImage"),
            ("ee_pose", "geometry_msgs/msg/PoseStamped"),
            ("gripper", "sensor_msgs/msg/JointState"),
            ("chunk", CHUNK_TYPE),
            ("command", "std_msgs/msg/Float32MultiArray"),
            ("intervention", "std_msgs/msg/Bool"),
        ]:
            log.topic(TOPICS[key], msgtype)
        orientation = types("geometry_msgs/msg/Quaternion")(
            x=0.0, y=np.sqrt(0.5), z=0.0, w=np.sqrt(0.5)
        )
        for step, jpeg in rollout.frames:
            stamp = step_stamp(step)
            events.append(
                (
                    stamp + int(rng.integers(2_000_000, 6_000_000)),
                    TOPICS["camera"],
                    types("sensor_msgs/msg/CompressedImage")(
                        header=log.header(stamp, "corner_camera"),
                        format="jpeg",
                        data=np.frombuffer(jpeg, np.uint8),
                    ),
                )
            )
        for step, position, opening in rollout.states:
            stamp = step_stamp(step) + int(rng.normal(0, 400_000))  # driver clock jitter
            point = types("geometry_msgs/msg/Point")(
                x=float(position[0]), y=float(position[1]), z=float(position[2])
            )
            events.append(
                (
                    step_stamp(step) + 800_000,
                    TOPICS["ee_pose"],
                    types("geometry_msgs/msg/PoseStamped")(
                        header=log.header(stamp, "world"),
                        pose=types("geometry_msgs/msg/Pose")(
                            position=point, orientation=orientation
                        ),
                    ),
                )
            )
            events.append(
                (
                    step_stamp(step) + 900_000,
                    TOPICS["gripper"],
                    types("sensor_msgs/msg/JointState")(
                        header=log.header(stamp),
                        name=["gripper_opening"],
                        position=np.array([opening]),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
        for step, chunk in rollout.chunks:
            events.append(
                (
                    step_stamp(step) + 1_500_000,
                    TOPICS["chunk"],
                    types(CHUNK_TYPE)(
                        header=log.header(step_stamp(step), "world"),
                        names=ACTION_NAMES,
                        period=CONTROL_DT_NS / 1e9,
                        data=chunk.ravel(),
                    ),
                )
            )
        layout = types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        for step, action in rollout.commands:
            events.append(
                (
                    step_stamp(step) + 100_000,
                    TOPICS["command"],
                    types("std_msgs/msg/Float32MultiArray")(layout=layout, data=action.copy()),
                )
            )
        if rollout.stopped_at is not None:
            events.append(
                (
                    step_stamp(rollout.stopped_at),
                    TOPICS["intervention"],
                    types("std_msgs/msg/Bool")(data=True),
                )
            )
        for log_ns, topic, message in sorted(events, key=lambda e: (e[0], e[1])):
            log.write(topic, log_ns, message)
    sidecar = {
        "success": None if rollout.stopped_at is not None else rollout.success,
        "verified": verified and rollout.stopped_at is None,
        "termination": rollout.termination,
        "t_max_s": MAX_STEPS * CONTROL_DT_NS / 1e9,
        "policy_id": rollout.policy.policy_id,
        "round": rollout.policy.round,
        "task": "insert the peg into the hole from the side",
        "sim_reward": [float(f"{r:.{SIM_REWARD_DIGITS}g}") for r in rollout.rewards],
    }
    (directory / f"{rollout.name}.outcome.yaml").write_text(yaml.safe_dump(sidecar, sort_keys=True))
    return path
