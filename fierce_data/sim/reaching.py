"""Scripted example logs for tests and benchmarks, recorded with the real rosbags writers.

:func:`write_reaching_log` records a two-link arm reaching episode laid out like a real robot
log (JPEG camera at 10 Hz, jittered joint states at 50 Hz, a trajectory controller receiving
planned chunks, a gripper, a controller state of a custom type only defined inside the log,
and an outcome sidecar); its knobs plant the defects tests need (gaps, rewound stamps, missing
topics, interventions). Kinematics only: real physics is in :mod:`fierce_data.sim`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from .log_writer import LogFormat, LogWriter, log_path

CONTROLLER_STATE_TYPE = "control_msgs/msg/JointTrajectoryControllerState"
CONTROLLER_STATE_MSG = """std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint reference
trajectory_msgs/JointTrajectoryPoint feedback
trajectory_msgs/JointTrajectoryPoint error
trajectory_msgs/JointTrajectoryPoint output
"""


@dataclass(frozen=True)
class ReachingEpisode:
    """A scripted reaching episode; the knobs make the defects tests need."""

    seed: int = 0
    duration_s: float = 4.0
    camera_hz: float = 10.0
    state_hz: float = 50.0
    replan_hz: float = 5.0
    horizon: int = 8
    point_period_s: float = 0.04
    command_noise: float = 0.03  # std of the planner's target error per plan (rad)
    planner_bias: float = 0.0  # a constant planner error (rad); 0.1 or more misses the target
    image_size: int = 64
    start_ns: int = 1_700_000_000_000_000_000
    state_gap_s: tuple[float, float] | None = None  # no joint states in this window
    state_stamp_rewind_at: int | None = None  # header stamps jump back at this message
    state_header_offset_s: float = 0.0  # joint state headers from a clock this far ahead
    command_log_delay_s: float = 0.0  # trajectories stamped and logged this long after they run
    state_scale: float = 1.0  # logged joint states = scale x angles (180 / pi: degrees)
    hold_s: float = 0.5  # recording goes on this long after the target is reached
    finger_joints: int = 0  # extra JointState entries (a different robot layout)
    command_scale: float = 1.0  # logged command = scale x planned (180 / pi: degrees)
    freeze_camera_after_s: float | None = None  # the camera repeats its last frame after this
    freeze_camera_until_s: float | None = None  # ... and is live again from here
    camera_noise: float = 2.0  # std of the sensor noise (0: a noise-free, rendered camera)
    hold_tremor_rad: float = 0.0  # joint tremor (amplitude, 2 Hz) once the target is reached
    omit_topics: tuple[str, ...] = ()
    intervention_at_s: float | None = None
    verified: bool = True
    policy_id: str = "scripted-v1"
    round: int = 0
    extra_sidecar: dict = field(default_factory=dict)


JOINTS = ("shoulder", "elbow")
LINKS = (0.30, 0.25)  # metres


def _draw(
    angles: np.ndarray,
    target: np.ndarray,
    size: int,
    grip: float,
    rng: np.random.Generator,
    noise: float = 2.0,
) -> bytes:
    """The arm as a camera would see it, with sensor noise (no two frames are equal unless
    ``noise`` is 0)."""
    image = np.full((size, size, 3), 235, np.uint8)
    scale, origin = size / 1.3, np.array([size / 2, size / 2])
    elbow = origin + scale * LINKS[0] * np.array([np.cos(angles[0]), np.sin(angles[0])])
    tip = elbow + scale * LINKS[1] * np.array([np.cos(angles.sum()), np.sin(angles.sum())])
    cv2.circle(image, tuple(int(v) for v in origin + scale * target), 3, (40, 40, 220), -1)
    cv2.line(image, tuple(int(v) for v in origin), tuple(int(v) for v in elbow), (60, 60, 60), 2)
    cv2.line(image, tuple(int(v) for v in elbow), tuple(int(v) for v in tip), (200, 120, 40), 2)
    cv2.circle(image, tuple(int(v) for v in tip), 2 + int(2 * (1 - grip)), (20, 160, 20), -1)
    noisy = np.clip(image + rng.normal(0, noise, image.shape), 0, 255).astype(np.uint8)
    ok, buffer = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buffer.tobytes()


def _tip(angles: np.ndarray) -> np.ndarray:
    return np.array(
        [
            LINKS[0] * np.cos(angles[0]) + LINKS[1] * np.cos(angles.sum()),
            LINKS[0] * np.sin(angles[0]) + LINKS[1] * np.sin(angles.sum()),
        ]
    )


def write_reaching_log(
    directory: Path, name: str, fmt: LogFormat, episode: ReachingEpisode = ReachingEpisode()
) -> Path:
    """Record one episode; returns the log path (the sidecar is ``<name>.outcome.yaml``)."""
    rng = np.random.default_rng(episode.seed)
    path = log_path(directory, name, fmt)
    target_angles = rng.uniform([-1.2, 0.4], [1.2, 1.6])
    target = _tip(target_angles)
    angles = rng.uniform([-1.5, 0.2], [1.5, 1.8])
    dt = 0.002  # physics step of the scripted arm
    n_sim = int(episode.duration_s / dt)
    reached_at = None
    gripper_width = 0.08
    plan: tuple[int, np.ndarray, int] | None = None  # (stamp, points, period)
    next_camera = next_state = next_plan = 0.0
    state_index = 0
    with LogWriter(path, fmt, {CONTROLLER_STATE_TYPE: CONTROLLER_STATE_MSG}) as log:
        topics = {
            "/camera/front/compressed": "sensor_msgs/msg/CompressedImage",
            "/joint_states": "sensor_msgs/msg/JointState",
            "/arm/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
            "/arm/controller_state": CONTROLLER_STATE_TYPE,
            "/gripper/command": "std_msgs/msg/Float64",
            "/gripper/width": "std_msgs/msg/Float64",
            "/intervention": "std_msgs/msg/Bool",
        }
        for topic, msgtype in topics.items():
            if topic not in episode.omit_topics:
                log.topic(topic, msgtype)

        def write(topic: str, log_ns: int, message: object) -> None:
            if topic not in episode.omit_topics:
                log.write(topic, log_ns, message)

        Point = log.types("trajectory_msgs/msg/JointTrajectoryPoint")
        for k in range(n_sim):
            t = k * dt
            now = episode.start_ns + int(round(t * 1e9))
            if t >= next_plan:
                period = int(episode.point_period_s * 1e9)
                steps = np.linspace(0, 1, episode.horizon + 1)[1:, None]
                noisy = (
                    target_angles + episode.planner_bias + rng.normal(0, episode.command_noise, 2)
                )
                points = angles + np.minimum(1.0, 0.5 + steps) * (noisy - angles) * steps
                plan = (now, points, period)
                late = now + int(round(episode.command_log_delay_s * 1e9))
                msg = log.types("trajectory_msgs/msg/JointTrajectory")(
                    header=log.header(late, "base_link"),
                    joint_names=list(JOINTS),
                    points=[
                        Point(
                            positions=p * episode.command_scale,
                            velocities=np.zeros(0),
                            accelerations=np.zeros(0),
                            effort=np.zeros(0),
                            time_from_start=log.duration(i * period),
                        )
                        for i, p in enumerate(points)
                    ],
                )
                write("/arm/joint_trajectory", late + int(rng.integers(0, 300_000)), msg)
                next_plan += 1.0 / episode.replan_hz
            if plan is not None:
                index = min((now - plan[0]) // plan[2], len(plan[1]) - 1)
                angles = angles + (plan[1][index] - angles) * min(1.0, dt / 0.05)
            if reached_at is None and np.linalg.norm(_tip(angles) - target) < 0.02:
                reached_at = t
            if reached_at is not None and episode.hold_tremor_rad:
                wobble = np.cos(2 * np.pi * 2.0 * (t - reached_at)) - np.cos(
                    2 * np.pi * 2.0 * (t - dt - reached_at)
                )
                angles = angles + episode.hold_tremor_rad * wobble
            closing = reached_at is not None
            gripper_width += ((0.0 if closing else 0.08) - gripper_width) * min(1.0, dt / 0.1)
            if t >= next_state:
                skip = episode.state_gap_s and episode.state_gap_s[0] <= t < episode.state_gap_s[1]
                if not skip:
                    stamp = now + int(rng.normal(0, 1.5e6))
                    stamp += int(round(episode.state_header_offset_s * 1e9))
                    if episode.state_stamp_rewind_at == state_index:
                        stamp -= 500_000_000
                    state_index += 1
                    fingers = [f"finger{j}" for j in range(episode.finger_joints)]
                    width = np.full(episode.finger_joints, gripper_width / 2)
                    write(
                        "/joint_states",
                        now + 400_000,
                        log.types("sensor_msgs/msg/JointState")(
                            header=log.header(stamp),
                            name=[*JOINTS, *fingers],
                            position=np.concatenate([angles * episode.state_scale, width]),
                            velocity=np.zeros(2 + len(fingers)),
                            effort=np.zeros(2 + len(fingers)),
                        ),
                    )
                    feedback = Point(
                        positions=angles.copy(),
                        velocities=np.zeros(2),
                        accelerations=np.zeros(0),
                        effort=np.zeros(0),
                        time_from_start=log.duration(0),
                    )
                    write(
                        "/arm/controller_state",
                        now + 500_000,
                        log.types(CONTROLLER_STATE_TYPE)(
                            header=log.header(stamp),
                            joint_names=list(JOINTS),
                            reference=feedback,
                            feedback=feedback,
                            error=feedback,
                            output=feedback,
                        ),
                    )
                    write(
                        "/gripper/width",
                        now + 450_000,
                        log.types("std_msgs/msg/Float64")(data=gripper_width),
                    )
                next_state += 1.0 / episode.state_hz
            if t >= next_camera:
                frozen = episode.freeze_camera_after_s is not None and (
                    episode.freeze_camera_after_s
                    <= t
                    < (episode.freeze_camera_until_s or float("inf"))
                )
                if not frozen:
                    frame = _draw(
                        angles,
                        target,
                        episode.image_size,
                        gripper_width / 0.08,
                        rng,
                        episode.camera_noise,
                    )
                write(
                    "/camera/front/compressed",
                    now + int(rng.integers(2_000_000, 6_000_000)),
                    log.types("sensor_msgs/msg/CompressedImage")(
                        header=log.header(now, "camera"),
                        format="jpeg",
                        data=np.frombuffer(frame, np.uint8),
                    ),
                )
                write(
                    "/gripper/command",
                    now,
                    log.types("std_msgs/msg/Float64")(data=0.0 if closing else 0.08),
                )
                next_camera += 1.0 / episode.camera_hz
            if (
                episode.intervention_at_s is not None
                and abs(t - episode.intervention_at_s) < dt / 2
            ):
                write("/intervention", now, log.types("std_msgs/msg/Bool")(data=True))
            if reached_at is not None and t > reached_at + episode.hold_s:
                break
    success = reached_at is not None
    sidecar = {
        "success": success,
        "verified": episode.verified,
        "termination": "success" if success else "deadline",
        "t_max_s": episode.duration_s,
        "policy_id": episode.policy_id,
        "round": episode.round,
        **episode.extra_sidecar,
    }
    (directory / f"{name}.outcome.yaml").write_text(yaml.safe_dump(sidecar, sort_keys=True))
    return path
