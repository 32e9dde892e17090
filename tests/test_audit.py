"""The audit on data with known ground truth: each planted defect is flagged by the right check
with the right severity, and the clean version of the same data has no severe finding."""

from __future__ import annotations

import copy
import re
from dataclasses import replace

import cv2
import numpy as np
import polars as pl
import pytest
import yaml
from typer.testing import CliRunner

from cli.main import app
from fierce_data.audit.checks import audit_dataset
from fierce_data.audit.report import write_report
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.restore.run import restore
from fierce_data.sim.log_writer import LogWriter
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import load_config, parse_config

from .conftest import BRIDGE, ROOT, config_with
from .test_alignment import MS, T0, base_config

BRIDGE_CONFIG = ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"
SAMPLE_LOGS = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:10]


def severe(findings, check=None):
    return [f for f in findings if f.severity == "severe" and (check is None or f.check == check)]


def audit(tmp_path, inputs, config, name="out"):
    out = tmp_path / name
    restore(inputs, config, out)
    return audit_dataset(out), out


def sample_config(**command_changes):
    data = yaml.safe_load(SAMPLE_CONFIG.read_text())
    data["command"] = {**copy.deepcopy(data["command"]), **command_changes}
    return parse_config(data, "sample variant")


def test_clean_sample_has_no_severe_finding(tmp_path):
    findings, out = audit(tmp_path, SAMPLE_LOGS, sample_config())
    assert severe(findings) == []
    summary = write_report(out, findings)
    assert summary["sources"]["metaworld_peg_insert_side"]["episodes"] == len(SAMPLE_LOGS)
    assert (out / "audit" / "report.md").read_text().startswith("# Audit report")
    assert pl.read_parquet(out / "audit" / "findings.parquet").height == len(findings)


def test_inverted_gripper_is_flagged(tmp_path):
    inverted = sample_config(gripper_convention={"open": 1.0, "closed": -1.0})
    findings, _ = audit(tmp_path, SAMPLE_LOGS, inverted)
    flagged = {f.parent_id for f in severe(findings, "gripper_agreement")}
    assert len(flagged - {None}) >= len(SAMPLE_LOGS) // 2  # clear episodes alone
    assert None in flagged  # and the source as a whole, pooling the noisy episodes
    assert all("inverted" in f.evidence for f in severe(findings, "gripper_agreement"))


def test_centimetres_declared_as_metres_are_flagged(tmp_path):
    findings, _ = audit(tmp_path, SAMPLE_LOGS[:4], sample_config(units={"position": "m"}))
    assert len({f.parent_id for f in severe(findings, "position_scale")}) == 4


def _reaching(tmp_path, name, **knobs):
    (tmp_path / "logs").mkdir(exist_ok=True)
    return write_reaching_log(
        tmp_path / "logs", name, "ros2_mcap", ReachingEpisode(seed=4, duration_s=2.0, **knobs)
    )


def test_degrees_declared_as_radians_are_flagged(tmp_path):
    clean = _reaching(tmp_path, "clean")
    degrees = _reaching(tmp_path, "degrees", command_scale=180 / np.pi)
    findings, _ = audit(tmp_path, [clean], config_with(), "clean")
    assert severe(findings) == []
    findings, _ = audit(tmp_path, [degrees], config_with(), "degrees")
    [finding] = severe(findings, "angle_units")
    assert finding.field == "command" and "degrees" in finding.evidence


def test_frozen_camera_is_flagged(tmp_path):
    frozen = _reaching(tmp_path, "frozen", freeze_camera_after_s=0.5, hold_s=2.0)
    clean = _reaching(tmp_path, "moving", hold_s=2.0)
    findings, _ = audit(tmp_path, [frozen, clean], config_with())
    [finding] = severe(findings)  # the same episode with a live camera has none
    assert finding.check == "frozen_stream" and finding.field == "camera_front"
    assert finding.value >= 0.5 and "frozen" in finding.parent_id


def test_non_monotonic_timestamps_are_flagged(tmp_path):
    rewound = _reaching(tmp_path, "rewound", state_stamp_rewind_at=20)
    clean = _reaching(tmp_path, "clean")
    findings, _ = audit(tmp_path, [rewound, clean], config_with())
    [finding] = severe(findings)
    assert finding.check == "timestamp_monotonic" and finding.field == "/joint_states"


def _frame_and_state(log, now: int, k: int, names: list[str], position: np.ndarray) -> None:
    """A tiny distinct JPEG on /cam and a JointState on /state, both stamped now."""
    log.write(
        "/cam",
        now,
        log.types("sensor_msgs/msg/CompressedImage")(
            header=log.header(now),
            format="jpeg",
            data=np.frombuffer(b"\xff\xd8\xff\xe0" + bytes([k]) * 20, np.uint8),
        ),
    )
    log.write(
        "/state",
        now,
        log.types("sensor_msgs/msg/JointState")(
            header=log.header(now),
            name=names,
            position=position.copy(),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        ),
    )


def _pose_log(path, unit_scale: float, quaternion_scale: float = 1.0, state_scale: float = 1.0):
    """End-effector pose commands (absolute, position in metres x unit_scale, orientation a
    quaternion x quaternion_scale) at 10 Hz."""
    with LogWriter(path, "ros2_mcap") as log:
        for topic, msgtype in [
            ("/cam", "sensor_msgs/msg/CompressedImage"),
            ("/state", "sensor_msgs/msg/JointState"),
            ("/target", "geometry_msgs/msg/PointStamped"),
            ("/pose", "geometry_msgs/msg/PoseStamped"),
        ]:
            log.topic(topic, msgtype)
        rng = np.random.default_rng(1)
        walk = np.array([0.4, 0.0, 0.3]) + np.cumsum(rng.normal(0, 0.01, (41, 3)), axis=0)
        for k in range(40):
            now = T0 + k * 100 * MS
            _frame_and_state(log, now, k, ["x", "y", "z"], walk[k] * state_scale)
            target = walk[k + 1] * unit_scale  # where the arm goes next
            point = log.types("geometry_msgs/msg/Point")(x=target[0], y=target[1], z=target[2])
            log.write(
                "/target",
                now,
                log.types("geometry_msgs/msg/PointStamped")(header=log.header(now), point=point),
            )
            q = np.array([0.0, np.sin(k / 20), 0.0, np.cos(k / 20)]) * quaternion_scale
            orientation = log.types("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])
            log.write(
                "/pose",
                now,
                log.types("geometry_msgs/msg/PoseStamped")(
                    header=log.header(now),
                    pose=log.types("geometry_msgs/msg/Pose")(
                        position=point, orientation=orientation
                    ),
                ),
            )
    return path


def _pose_config(unit: str):
    config = base_config(
        state__fields=["position"],
        state__names=["x", "y", "z"],
        command={
            "topic": "/target",
            "fields": ["point"],
            "names": ["x", "y", "z"],
            "space": "eef_pose_absolute",
            "dim_kinds": ["position"] * 3,
            "frame": "base",
            "units": {"position": unit},
            "stamp": "header",
            "max_age_ms": 150,
        },
    )
    return parse_config(config, "pose")


def test_millimetres_declared_as_metres_are_flagged(tmp_path):
    log = _pose_log(tmp_path / "mm", 1000.0)
    findings, _ = audit(tmp_path, [log], _pose_config("m"), "as-m")
    [finding] = severe(findings, "position_scale")
    assert "millimetres" in finding.evidence
    findings, _ = audit(tmp_path, [log], _pose_config("mm"), "as-mm")
    assert severe(findings) == []


@pytest.mark.parametrize("scale", [1.0, 1.3])
def test_quaternion_norms(tmp_path, scale):
    log = _pose_log(tmp_path / "pose", 1.0, quaternion_scale=scale)
    config = base_config(
        state__fields=["position"],
        state__names=["x", "y", "z"],
        command={
            "topic": "/pose",
            "fields": ["pose"],
            "space": "eef_pose_absolute",
            "rotation": "quaternion_xyzw",
            "frame": "base",
            "stamp": "header",
            "max_age_ms": 150,
        },
    )
    findings, _ = audit(tmp_path, [log], parse_config(config, "quaternions"))
    flagged = severe(findings, "quaternion_norm")
    assert len(flagged) == (scale != 1.0)
    assert severe(findings, "position_scale") == []


def _delta_log(path, measured: bool):
    """Joint delta commands at the camera rate; either the measured displacement itself or a
    command the arm only partly follows."""
    rng = np.random.default_rng(2)
    with LogWriter(path, "ros2_mcap") as log:
        Array = log.types("std_msgs/msg/Float64MultiArray")
        layout = log.types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        for topic, msgtype in [
            ("/cam", "sensor_msgs/msg/CompressedImage"),
            ("/state", "sensor_msgs/msg/JointState"),
            ("/cmd", "std_msgs/msg/Float64MultiArray"),
        ]:
            log.topic(topic, msgtype)
        state = np.zeros(2)
        for k in range(60):
            now = T0 + k * 100 * MS
            intended = rng.normal(0, 0.05, 2)
            realized = 0.6 * intended + rng.normal(0, 0.02, 2)
            command = realized + rng.normal(0, 1e-6, 2) if measured else intended
            _frame_and_state(log, now, k, ["j0", "j1"], state)
            log.write("/cmd", now, Array(layout=layout, data=command))
            state = state + realized
    return path


@pytest.mark.parametrize("measured", [True, False])
def test_actions_that_are_measured_displacement(tmp_path, measured):
    config = parse_config(
        base_config(
            state__fields=["position"], state__stamp="header", command__space="joint_delta"
        ),
        "delta",
    )
    findings, _ = audit(tmp_path, [_delta_log(tmp_path / "log", measured)], config)
    flagged = severe(findings)
    assert [f.check for f in flagged] == (["measured_displacement"] if measured else [])
    if measured:
        assert "action semantics unknown" in flagged[0].evidence
    [info] = [f for f in findings if f.check == "action_semantics"]
    assert (info.value > 0.99) == measured


def test_audit_cli_exit_codes_and_report(tmp_path):
    clean = _reaching(tmp_path, "clean")
    restore([clean], config_with(), tmp_path / "ok")
    runner = CliRunner()
    result = runner.invoke(app, ["audit", str(tmp_path / "ok")])
    assert result.exit_code == 0, result.output
    assert (
        "# Audit report" in result.output and (tmp_path / "ok" / "audit" / "report.json").exists()
    )
    frozen = _reaching(tmp_path, "frozen", freeze_camera_after_s=0.5, hold_s=2.0)
    restore([frozen], config_with(), tmp_path / "bad")
    result = runner.invoke(app, ["audit", str(tmp_path / "bad"), "--format", "json"])
    assert result.exit_code == 1
    assert '"frozen_stream/severe": 1' in result.output


def test_a_state_clock_ahead_of_the_recorder_is_found_and_its_declared_offset_corrects_it(
    tmp_path,
):
    """Joint-state headers from a clock 200 s ahead (the Franka recording): every step is
    invalid, and the audit says why; declaring the stream's offset restores it."""
    skewed = _reaching(tmp_path, "skewed", state_header_offset_s=200.0)
    clean = _reaching(tmp_path, "clean")
    findings, out = audit(tmp_path, [skewed, clean], config_with(), "plain")
    [finding] = severe(findings)  # the twin with one clock has none
    assert (finding.check, finding.field) == ("clock_skew", "state")
    assert "skewed" in finding.parent_id and finding.value == pytest.approx(200.0, abs=0.01)
    assert "ahead of" in finding.evidence and "offset_ms" in finding.evidence
    valid = dict(
        pl.read_parquet(out / "*" / "episodes.parquet")
        .select(pl.col("source_path").str.contains("skewed"), "num_valid_steps")
        .iter_rows()
    )
    assert valid[True] == 0 and valid[False] > 0
    corrected, out = audit(tmp_path, [skewed], config_with({"state.offset_ms": -200_000}), "fix")
    assert severe(corrected) == []
    [row] = pl.read_parquet(out / "*" / "episodes.parquet").iter_rows(named=True)
    assert row["num_valid_steps"] == valid[False]  # the same steps as the twin
    [state] = [s for s in row["streams"] if s["role"] == "state"]
    assert state["stamp_offset_ns"] == -200_000 * 1_000_000


@pytest.mark.parametrize("delay_s", [0.3, 0.5])
def test_commands_logged_after_the_motion_they_caused_are_flagged(tmp_path, delay_s):
    (tmp_path / "logs").mkdir()
    late, clean = (
        write_reaching_log(
            tmp_path / "logs",
            name,
            "ros2_mcap",
            ReachingEpisode(seed=4, duration_s=4.0, hold_s=1.0, command_log_delay_s=delay),
        )
        for name, delay in (("late", delay_s), ("clean", 0.0))
    )
    findings, _ = audit(tmp_path, [late, clean], config_with())
    [finding] = severe(findings)  # the twin, logged when sent, has none
    assert (finding.check, finding.field) == ("command_lags_state", "command")
    assert "late" in finding.parent_id
    # ms, negative: the state moves first, by the delay less the controller's own (~50 ms)
    assert -delay_s * 1000 - 30 <= finding.value <= -delay_s * 1000 + 100
    [timing] = [f for f in findings if f.check == "command_timing"]
    assert "clean" in timing.parent_id and timing.value >= 0


def _timing(findings):
    """The one command timing finding of a single-episode audit."""
    [finding] = [f for f in findings if f.check in ("command_timing", "command_lags_state")]
    return finding


def _timed_reaching(tmp_path, name, stamp_delay_s):
    """The reaching episode of the timing tests, its trajectories stamped ``stamp_delay_s``
    after they were applied (negative: before; the motion is the same at any delay)."""
    (tmp_path / "logs").mkdir(exist_ok=True)
    episode = ReachingEpisode(seed=4, duration_s=4.0, hold_s=1.0, command_log_delay_s=stamp_delay_s)
    return write_reaching_log(tmp_path / "logs", name, "ros2_mcap", episode)


OFFSET_MS = re.compile(r"command\.offset_ms: (-?[0-9.]+)")


@pytest.mark.parametrize("late_s, severity", [(0.1, "warning"), (0.2, "severe")])
def test_a_command_clock_running_late_is_measured_at_the_stamps_and_its_offset_corrects_it(
    tmp_path, late_s, severity
):
    """Trajectories stamped 100 or 200 ms after they were applied: the state moves before
    its command. The lag is measured on a 10 ms grid, not in 100 ms steps: the late log's lag
    is its clean twin's (the same motion, stamped when sent: the controller's own delay) less
    the delay, within 30 ms; under a step it is a warning, from a step on severe. The finding
    names the offset that corrects it, and declaring it leaves a state that follows its
    command (info, within 30 ms of 0)."""
    late = _timed_reaching(tmp_path, "late", late_s)
    clean = _timed_reaching(tmp_path, "clean", 0.0)
    findings, _ = audit(tmp_path, [late], config_with(), "late")
    twin, _ = audit(tmp_path, [clean], config_with(), "clean")
    lagged, own = _timing(findings), _timing(twin)
    assert (own.check, own.severity, own.field) == ("command_timing", "info", "command")
    assert 0 <= own.value <= 100 and not OFFSET_MS.search(own.evidence)
    assert (lagged.check, lagged.field) == ("command_lags_state", "command")
    assert lagged.severity == severity
    assert abs(lagged.value - (own.value - late_s * 1000)) <= 30
    assert severe(findings) == ([lagged] if severity == "severe" else []) and severe(twin) == []
    [offset] = OFFSET_MS.findall(lagged.evidence)
    assert float(offset) == lagged.value  # brings each command to the start of its motion
    declared = config_with({"command.offset_ms": float(offset)})
    corrected, out = audit(tmp_path, [late], declared, "fix")
    fixed = _timing(corrected)
    assert (fixed.check, fixed.severity) == ("command_timing", "info") and abs(fixed.value) <= 30
    assert severe(corrected) == []
    [row] = pl.read_parquet(out / "*" / "episodes.parquet").iter_rows(named=True)
    [command] = [s for s in row["streams"] if s["role"] == "command"]
    assert command["stamp_offset_ns"] == round(float(offset) * 1e6)


def test_a_control_delay_is_a_figure_not_a_defect(tmp_path):
    """Trajectories stamped 150 ms before the arm acts on them (a controller that applies each
    command 150 ms after it arrives): the state follows its command by the clean twin's delay
    plus 150 ms (within 30 ms: finer than the 100 ms steps), reported as info with no offset
    to declare."""
    delayed = _timed_reaching(tmp_path, "delayed", -0.15)
    clean = _timed_reaching(tmp_path, "clean", 0.0)
    findings, _ = audit(tmp_path, [delayed], config_with(), "delayed")
    twin, _ = audit(tmp_path, [clean], config_with(), "clean")
    delay, own = _timing(findings), _timing(twin)
    assert (delay.check, delay.severity, delay.field) == ("command_timing", "info", "command")
    assert abs(delay.value - (own.value + 150)) <= 30
    assert not OFFSET_MS.search(delay.evidence) and "follows the command by" in delay.evidence
    assert severe(findings) == []


def test_a_camera_frozen_for_a_while_masks_only_the_samples_in_that_time(tmp_path):
    from fierce_data.label.run import label_dataset

    (tmp_path / "logs").mkdir()
    moving = ReachingEpisode(seed=4, duration_s=3.0, command_noise=0.3, hold_s=5.0)  # keeps moving
    frozen = write_reaching_log(
        tmp_path / "logs",
        "frozen",
        "ros2_mcap",
        replace(moving, freeze_camera_after_s=0.8, freeze_camera_until_s=1.6),
    )
    findings, out = audit(tmp_path, [frozen], config_with())
    write_report(out, findings)
    [finding] = severe(findings)
    assert (finding.check, finding.field) == ("frozen_stream", "camera_front")
    first, last = finding.first_ns, finding.last_ns
    start = ReachingEpisode().start_ns
    assert abs(first - start - 0.7e9) < 5e6 and abs(last - start - 1.5e9) < 5e6  # repeated frames
    label_dataset(out, tmp_path / "samples")
    windows = pl.read_parquet(tmp_path / "samples" / "*" / "samples-*.parquet").filter(
        pl.col("sample_kind") == "window"
    )
    corrupt = windows["reason_progress"].fill_null("").str.contains("observation_corrupt")
    masked, kept = windows.filter(corrupt)["timestamp_ns"], windows.filter(~corrupt)["timestamp_ns"]
    # a window uses frames from 2 x 2 steps (400 ms) before its anchor to its chunk's end,
    # 8 points of 40 ms after it: masked exactly when that span meets the frozen time
    ahead, behind, slack = 320_000_000, 400_000_000, 100_000_000
    assert len(masked) and ((masked >= first - ahead - slack) & (masked <= last + behind)).all()
    assert ((kept < first - ahead + slack) | (kept > last + behind - slack)).all()
    assert (kept < first).sum() >= 1 and (kept > last).sum() >= 5  # before and after


def test_a_noise_free_camera_on_a_nearly_still_arm_is_not_frozen(tmp_path):
    """A rendered camera (no sensor noise) repeats its frame while the arm trembles by a few
    millimetres at the tip, sub-pixel: no severe finding, only the report that it is still."""
    still = _reaching(
        tmp_path,
        "still",
        hold_s=2.0,
        camera_noise=0.0,
        command_noise=0.0,
        hold_tremor_rad=0.005,
    )
    findings, _ = audit(tmp_path, [still], config_with())
    assert severe(findings) == []
    [frozen] = [f for f in findings if f.check == "frozen_stream"]
    assert frozen.severity == "info" and "at rest" in frozen.evidence and frozen.value >= 0.5


def test_joint_states_in_degrees_are_flagged_and_declared_units_convert_them(tmp_path):
    degrees = _reaching(tmp_path, "degrees", state_scale=180 / np.pi)
    clean = _reaching(tmp_path, "clean")
    findings, _ = audit(tmp_path, [degrees, clean], config_with(), "undeclared")
    [finding] = severe(findings)  # the twin in radians has none
    assert (finding.check, finding.field) == ("state_units", "state")
    assert "degrees" in finding.parent_id and "look like degrees" in finding.evidence
    declared = config_with({"state.units": {"angle": "deg"}, "state.dim_kinds": ["angle"] * 2})
    findings, out = audit(tmp_path, [degrees], declared, "declared")
    assert severe(findings) == []
    _, twin = audit(tmp_path, [clean], config_with(), "twin")
    converted = np.stack(pl.read_parquet(out / "*" / "steps-*.parquet")["state"].drop_nulls())
    radians = np.stack(pl.read_parquet(twin / "*" / "steps-*.parquet")["state"].drop_nulls())
    assert np.allclose(converted, radians, atol=1e-5)
    [row] = pl.read_parquet(out / "*" / "episodes.parquet").iter_rows(named=True)
    assert '"angle_unit": "deg"' in row["state_convention"]


def test_a_state_in_millimetres_is_flagged_against_metre_commands(tmp_path):
    log = _pose_log(tmp_path / "mm-state", 1.0, state_scale=1000.0)
    findings, _ = audit(tmp_path, [log], _pose_config("m"), "undeclared")
    [finding] = severe(findings)
    assert finding.check == "state_units" and "millimetres" in finding.evidence
    clean = _pose_log(tmp_path / "m-state", 1.0)
    findings, _ = audit(tmp_path, [clean], _pose_config("m"), "twin")
    assert severe(findings) == []
    declared = parse_config(
        {
            **_pose_config("m").model_dump(mode="json"),
            "state": {
                **_pose_config("m").state.model_dump(mode="json"),
                "units": {"position": "mm"},
                "dim_kinds": ["position"] * 3,
            },
        },
        "declared",
    )
    findings, _ = audit(tmp_path, [log], declared, "declared")
    assert severe(findings) == []


def test_the_state_declared_as_the_arm_command_is_flagged(tmp_path):
    """The only workaround for a log without a command is to declare the state as the
    command; the audit says the command is the state, so action losses are masked."""
    log = _reaching(tmp_path, "log")
    as_command = config_with(
        {
            "command": {
                "topic": "/joint_states",
                "fields": ["position"],
                "names_field": "name",
                "space": "joint_position",
                "stamp": "header",
                "max_age_ms": 60,
            }
        }
    )
    findings, _ = audit(tmp_path, [log], as_command, "state-as-command")
    assert [f.check for f in severe(findings)] == ["command_is_state"]
    findings, _ = audit(tmp_path, [log], config_with(), "twin")
    assert severe(findings) == [] and not [f for f in findings if f.check == "command_is_state"]


def _camera_findings(findings):
    return [f for f in findings if f.field.startswith("camera_")]


def test_a_camera_frozen_while_the_arm_still_moves_is_severe_and_masks_that_time(tmp_path):
    """A camera with sensor noise repeats one frame from 1.1 s to 1.9 s while the arm settles
    on its target (the state covers 7 % of its episode range: under the 10 % any camera shows,
    above the 5 % that a camera whose frames never repeat cannot be still for): severe over
    the repeated frames, and the label stage masks the samples whose frames reach into them.
    Its twin, the same motion with a live camera, has no camera finding."""
    from fierce_data.label.run import label_dataset

    (tmp_path / "logs").mkdir()
    settling = ReachingEpisode(seed=0, duration_s=3.0, hold_s=2.0)
    frozen, live = (
        write_reaching_log(tmp_path / "logs", name, "ros2_mcap", episode)
        for name, episode in (
            ("frozen", replace(settling, freeze_camera_after_s=1.2, freeze_camera_until_s=2.0)),
            ("live", settling),
        )
    )
    findings, out = audit(tmp_path, [frozen], config_with(), "frozen")
    [finding] = severe(findings)
    assert (finding.check, finding.field) == ("frozen_stream", "camera_front")
    first, last = finding.first_ns, finding.last_ns
    assert abs(first - settling.start_ns - 1.1e9) < 5e6  # the last live frame, then repeated
    assert abs(last - settling.start_ns - 1.9e9) < 5e6
    assert "the camera is frozen" in finding.evidence
    twin, _ = audit(tmp_path, [live], config_with(), "live")
    assert _camera_findings(twin) == [] and severe(twin) == []
    write_report(out, findings)
    label_dataset(out, tmp_path / "samples")
    windows = pl.read_parquet(tmp_path / "samples" / "*" / "samples-*.parquet").filter(
        pl.col("sample_kind") == "window"
    )
    anchors = windows["timestamp_ns"]
    corrupt = windows["reason_progress"].fill_null("").str.contains("observation_corrupt")
    inside = (anchors >= first) & (anchors <= last)
    # a window's frames run from 400 ms before its anchor to its chunk's end, 320 ms after
    apart = (anchors < first - 320_000_000) | (anchors > last + 400_000_000)
    assert inside.any() and corrupt.filter(inside).all()
    assert apart.any() and not corrupt.filter(apart).any()


def test_identical_frames_at_rest_are_a_warning_from_a_noisy_camera_a_static_scene_if_rendered(
    tmp_path,
):
    """The arm at rest from about 1 s (no planner noise). A camera with sensor noise repeats
    one frame from 1.2 s to 1.7 s: its frames otherwise always differ, so it froze (a
    warning over those frames). A rendered camera (no noise) repeats its frame from when the
    arm stops to the end: a static scene (info). Their twin, the noisy camera live, has no
    camera finding; none of them has a severe finding."""
    (tmp_path / "logs").mkdir()
    rest = ReachingEpisode(seed=4, duration_s=3.0, hold_s=1.5, command_noise=0.0)
    logs = {
        name: write_reaching_log(tmp_path / "logs", name, "ros2_mcap", episode)
        for name, episode in (
            ("frozen", replace(rest, freeze_camera_after_s=1.3, freeze_camera_until_s=1.8)),
            ("rendered", replace(rest, camera_noise=0.0)),
            ("live", rest),
        )
    }
    found = {name: audit(tmp_path, [log], config_with(), name) for name, log in logs.items()}
    assert all(severe(findings) == [] for findings, _ in found.values())
    [frozen] = _camera_findings(found["frozen"][0])
    assert (frozen.check, frozen.field) == ("frozen_stream", "camera_front")
    assert frozen.severity == "warning"
    assert abs(frozen.first_ns - rest.start_ns - 1.2e9) < 5e6
    assert abs(frozen.last_ns - rest.start_ns - 1.7e9) < 5e6
    assert "sensor noise" in frozen.evidence
    [static] = _camera_findings(found["rendered"][0])
    assert (static.check, static.severity) == ("frozen_stream", "info")
    assert "static scene" in static.evidence
    end = pl.read_parquet(found["rendered"][1] / "*" / "steps-*.parquet")["timestamp_ns"].max()
    assert 0.6e9 < static.first_ns - rest.start_ns < 1.3e9 and static.last_ns == end
    assert _camera_findings(found["live"][0]) == []


def _two_view_log(path, blank_side: bool):
    """4 s at 10 Hz: /cam, a live view with sensor noise; /side, live too or the all-black
    placeholder frames of a missing camera; joint states on a sine and a joint command one step
    ahead of them, all stamped in their headers."""
    rng = np.random.default_rng(3)
    with LogWriter(path, "ros2_mcap") as log:
        for topic, msgtype in [
            ("/cam", "sensor_msgs/msg/CompressedImage"),
            ("/side", "sensor_msgs/msg/CompressedImage"),
            ("/state", "sensor_msgs/msg/JointState"),
            ("/cmd", "std_msgs/msg/Float64MultiArray"),
        ]:
            log.topic(topic, msgtype)
        layout = log.types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        angles = lambda k: np.array([np.sin(k / 8), np.cos(k / 11)])  # noqa: E731
        for k in range(40):
            now = T0 + k * 100 * MS
            for topic, blank in (("/cam", False), ("/side", blank_side)):
                image = np.zeros((32, 32, 3), np.uint8)
                if not blank:
                    image[:] = 120
                    image[8 + k % 16 : 12 + k % 16, 8:12] = 250
                    image = np.clip(image + rng.normal(0, 2, image.shape), 0, 255)
                ok, jpeg = cv2.imencode(".jpg", image.astype(np.uint8))
                assert ok
                message = log.types("sensor_msgs/msg/CompressedImage")(
                    header=log.header(now), format="jpeg", data=jpeg.ravel()
                )
                log.write(topic, now, message)
            state = log.types("sensor_msgs/msg/JointState")(
                header=log.header(now),
                name=["j0", "j1"],
                position=angles(k),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            log.write("/state", now, state)
            command = log.types("std_msgs/msg/Float64MultiArray")(layout=layout, data=angles(k + 1))
            log.write("/cmd", now, command)
    return path


def test_a_blank_view_is_a_blank_stream_not_a_frozen_camera(tmp_path):
    """A second view that holds only all-black placeholder frames is one ``blank_stream``
    (severe: the view shows nothing), over the time of its frames, and no ``frozen_stream``;
    the twin with that view live has no camera finding. On the Bridge fixture the all-black
    ``image_3`` of every episode is a blank stream and its three cameras have no finding."""
    config = parse_config(
        base_config(
            cameras=[
                {"name": "cam", "topic": "/cam", "stamp": "header", "max_age_ms": 60},
                {"name": "side", "topic": "/side", "stamp": "header", "max_age_ms": 60},
            ],
            state__fields=["position"],
            state__stamp="header",
            state__max_age_ms=60,
        ),
        "two views",
    )
    findings, _ = audit(tmp_path, [_two_view_log(tmp_path / "blank-log", True)], config, "blank")
    [blank] = _camera_findings(findings)
    assert (blank.check, blank.severity, blank.field) == ("blank_stream", "severe", "camera_side")
    assert (blank.first_ns, blank.last_ns) == (T0, T0 + 39 * 100 * MS)
    assert "every pixel 0" in blank.evidence
    twin, _ = audit(tmp_path, [_two_view_log(tmp_path / "live-log", False)], config, "live")
    assert _camera_findings(twin) == [] and severe(twin) == []
    findings, out = audit(tmp_path, [BRIDGE], load_config(BRIDGE_CONFIG), "bridge")
    steps = (
        pl.read_parquet(out / "*" / "steps-*.parquet")
        .group_by("parent_id")
        .agg(
            pl.col("timestamp_ns").min().alias("first"), pl.col("timestamp_ns").max().alias("last")
        )
    )
    spans = {row["parent_id"]: (row["first"], row["last"]) for row in steps.iter_rows(named=True)}
    cameras = _camera_findings(findings)
    assert {(f.check, f.severity, f.field) for f in cameras} == {
        ("blank_stream", "severe", "camera_image_3")
    }
    assert {f.parent_id: (f.first_ns, f.last_ns) for f in cameras} == spans  # one per episode
