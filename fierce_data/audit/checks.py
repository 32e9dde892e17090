"""The audit: a source's declared conventions against what its restored data shows.

Every check reads one episode (its row and steps) and emits findings ``(source, parent_id,
field, check, severity, value, evidence)``. Severities: ``severe`` means the declaration and
the data disagree in a way that corrupts labels (later stages mask the losses the field
feeds); ``warning`` means something to look at; ``info`` records what a check could not test.
Nothing is fixed here: the data stays as restored, the findings travel beside it.

Checks (``CHECKS``): finite values; gripper range and binarity; gripper command against the
measured gripper (an inverted convention); a gripper or arm "command" that equals the
measured state; angle magnitudes against radians / degrees; position scale against metres /
millimetres; the state's units (magnitudes, and its scale against an absolute command);
absolute against delta commands; commands that are really measured displacement (command =
state[t+1] - state[t]); commands logged after the motion they caused; header clocks skewed
against the recorder's; timestamp jitter and gaps per stream; frozen streams (over the time
range of the repeated frames); raw quaternion norms; the share of invalid steps; and, from the
quarantine, non-monotonic timestamps.

A passive recording (no command logged, ``command_convention`` null) has nothing the command
checks (``COMMAND_CHECKS``) could test: they are skipped for it, and one ``info`` finding
(``no_command``) says so; the state, camera and timing checks run as for any episode.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa

from ..dataset.shards import StepBlock, step_blocks
from ..dataset.verify import read_manifest
from ..engine import Engine, map_ordered

SEVERITIES = ("severe", "warning", "info")
FINDING_SCHEMA = pa.schema(
    [
        ("source", pa.string(), False),
        ("parent_id", pa.string()),
        ("field", pa.string(), False),
        ("check", pa.string(), False),
        ("severity", pa.string(), False),
        ("value", pa.float64()),
        ("evidence", pa.string(), False),
        ("first_ns", pa.int64()),  # the time range a finding covers (null: the whole episode)
        ("last_ns", pa.int64()),
    ]
)

MAX_SPEED_M_S = 3.0  # no manipulator end effector moves faster; a larger delta is a unit error
MAX_ABS_POSITION_M = 3.0  # workspace bound for absolute end-effector positions
GRIPPER_TOLERANCE = 0.05


@dataclass(frozen=True)
class Finding:
    source: str
    parent_id: str | None
    field: str
    check: str
    severity: str
    value: float | None
    evidence: str
    first_ns: int | None = None  # the time range it covers; None: the whole episode
    last_ns: int | None = None


@dataclass
class EpisodeData:
    """What the checks see of one episode."""

    row: dict
    steps: pl.DataFrame
    convention: dict
    _matrices: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, row: dict, steps: pl.DataFrame) -> EpisodeData:
        """An episode row and its steps (sorted by step); a passive recording has an empty
        convention."""
        text = row.get("command_convention")
        return cls(row, steps.sort("step"), json.loads(text) if text else {})

    @property
    def has_command(self) -> bool:
        """False for a passive recording: no command column, no convention."""
        return self.row.get("command_convention") is not None

    @property
    def source(self) -> str:
        return self.row["source"]

    @property
    def parent_id(self) -> str:
        return self.row["parent_id"]

    def finding(
        self,
        field: str,
        check: str,
        severity: str,
        value: float | None,
        evidence: str,
        span: tuple[int, int] | None = None,
    ) -> Finding:
        return Finding(
            self.source,
            self.parent_id,
            field,
            check,
            severity,
            None if value is None else float(value),
            evidence,
            *(span or (None, None)),
        )

    def matrix(self, column: str) -> np.ndarray:
        """Rows of a vector column as (N, D) float64, NaN where null (built once per
        episode; checks must not modify it)."""
        if column not in self._matrices:
            self._matrices[column] = self._build_matrix(column)
        return self._matrices[column]

    def _build_matrix(self, column: str) -> np.ndarray:
        series = self.steps[column]
        width = series.dtype.size if hasattr(series.dtype, "size") else None
        values = series.to_list()
        width = width or next((len(v) for v in values if v is not None), 0)
        return np.array(
            [v if v is not None else [np.nan] * width for v in values], dtype=np.float64
        ).reshape(len(values), width)

    def column(self, column: str) -> np.ndarray:
        return self.steps[column].cast(pl.Float64).fill_null(np.nan).to_numpy()

    def kinds(self) -> list[str]:
        """Canonical command dimension kinds (the rotation block is 3 'angle' dims; none
        without a command)."""
        kinds = list(self.convention.get("raw_dim_kinds", []))
        if self.convention.get("canonical_rotation") == "axis_angle":
            first = kinds.index("angle")
            width = sum(1 for k in kinds if k == "angle")
            kinds = kinds[:first] + ["angle"] * 3 + kinds[first + width :]
        return kinds

    def gripper_command(self) -> np.ndarray | None:
        kinds = self.kinds()
        if "gripper" in kinds:
            return self.matrix("command")[:, kinds.index("gripper")]
        if "gripper_command" in self.steps.columns:
            return self.column("gripper_command")
        return None

    def gripper_convention(self) -> dict | None:
        if "gripper" in self.convention.get("raw_dim_kinds", []):
            return self.convention.get("gripper_convention")
        text = self.row.get("gripper_command_convention")
        return json.loads(text) if text else None


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) < 3 or a.std() < 1e-9 or b.std() < 1e-9:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def check_finite(ep: EpisodeData) -> Iterator[Finding]:
    for column in ("state", "command") if ep.has_command else ("state",):
        values = ep.matrix(column)
        present = ~np.isnan(values).all(axis=1)  # a null row is a missing value, not NaN
        bad = ~np.isfinite(values[present])
        if bad.any():
            yield ep.finding(
                column,
                "finite",
                "severe",
                int(bad.any(axis=1).sum()),
                f"{int(bad.sum())} NaN or infinite values in {column}",
            )


def check_gripper_range(ep: EpisodeData) -> Iterator[Finding]:
    closedness, convention = ep.gripper_command(), ep.gripper_convention()
    if closedness is None or convention is None or convention.get("relative"):
        return
    values = closedness[np.isfinite(closedness)]
    if not len(values):
        return
    outside = np.mean((values < -GRIPPER_TOLERANCE) | (values > 1 + GRIPPER_TOLERANCE))
    if outside > 0.01:
        yield ep.finding(
            "gripper_command",
            "gripper_range",
            "severe",
            outside,
            f"{outside:.0%} of gripper commands map outside [0, 1] (closedness "
            f"{values.min():.3g} .. {values.max():.3g}); the declared open "
            f"{convention['open']} / closed {convention['closed']} do not bound "
            "the data",
        )
    binary_share = np.mean((np.abs(values) < 0.02) | (np.abs(values - 1) < 0.02))
    if convention.get("binary") and binary_share < 0.95:
        yield ep.finding(
            "gripper_command",
            "gripper_binarity",
            "warning",
            binary_share,
            f"declared binary, but only {binary_share:.0%} of commands are at the "
            "open or closed value",
        )
    if (
        not convention.get("binary")
        and len(np.unique(np.round(values, 3))) <= 2
        and len(values) > 10
    ):
        yield ep.finding(
            "gripper_command",
            "gripper_binarity",
            "info",
            binary_share,
            "declared continuous, but commands take two values",
        )


def check_gripper_agreement(ep: EpisodeData) -> Iterator[Finding]:
    command = ep.gripper_command()
    if command is None or "gripper_state" not in ep.steps.columns:
        return
    state = ep.column("gripper_state")
    if np.nanstd(command) < 0.05 or np.nanstd(state) < 0.05:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "info",
            None,
            "gripper command or state does not move in this episode",
        )
        return
    lags = range(0, max(1, min(10, len(command) // 4)))
    corrs = [_corr(command[: len(command) - k], state[k:]) for k in lags]
    best = int(np.nanargmax(np.abs(corrs))) if np.isfinite(corrs).any() else None
    if best is None:
        return
    corr = corrs[best]
    if corr < -0.5:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "severe",
            corr,
            f"gripper command closedness and measured closedness anti-correlate "
            f"(r = {corr:.2f} at lag {best}): the declared convention looks "
            "inverted",
        )
    else:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "info",
            corr,
            f"r(command closedness, measured closedness) = {corr:.2f} at lag {best}",
        )
    same = np.nanmean(np.abs(command - state))
    if _corr(command, state) > 0.98 and same < 0.02:
        yield ep.finding(
            "gripper_command",
            "gripper_command_is_state",
            "severe",
            same,
            f"the gripper command equals the measured gripper state (mean |diff| "
            f"{same:.3g}, r = {_corr(command, state):.3f}): action semantics "
            "unknown",
        )


def check_angle_units(ep: EpisodeData) -> Iterator[Finding]:
    kinds = ep.kinds()
    angles = ep.matrix("command")[:, [i for i, k in enumerate(kinds) if k == "angle"]]
    angles = angles[np.isfinite(angles).all(axis=1)]
    if not angles.size:
        return
    p99 = float(np.percentile(np.abs(angles), 99))
    absolute = ep.convention["space"] in ("joint_position", "eef_pose_absolute")
    limit = 2 * np.pi + 0.5 if absolute else np.pi
    unit = ep.convention["angle_unit"]
    if p99 > limit:
        yield ep.finding(
            "command",
            "angle_units",
            "severe",
            p99,
            f"99th percentile |angle| is {p99:.3g} rad after converting from the "
            f"declared {unit}, beyond {limit:.2f} for {ep.convention['space']}: "
            "the angles look like degrees",
        )
    elif unit == "deg" and absolute and 0 < p99 < 0.02:
        yield ep.finding(
            "command",
            "angle_units",
            "warning",
            p99,
            f"declared degrees, but all angles are below {p99:.3g} rad after "
            "conversion: they may already be radians",
        )


def check_position_scale(ep: EpisodeData) -> Iterator[Finding]:
    kinds, space = ep.kinds(), ep.convention["space"]
    if not space.startswith("eef"):
        return
    positions = ep.matrix("command")[:, [i for i, k in enumerate(kinds) if k == "position"]]
    positions = positions[np.isfinite(positions).all(axis=1)]
    if not positions.size:
        return
    unit = ep.convention["position_unit"]
    if space == "eef_pose_absolute":
        p99 = float(np.percentile(np.abs(positions), 99))
        if p99 > MAX_ABS_POSITION_M:
            yield ep.finding(
                "command",
                "position_scale",
                "severe",
                p99,
                f"absolute positions reach {p99:.3g} m (99th percentile) after "
                f"converting from the declared {unit}: they look like millimetres",
            )
        return
    period = ep.row.get("command_period_ns")
    if not period:
        return
    rate = np.linalg.norm(positions, axis=1) / (period / 1e9)
    if space == "eef_twist":
        rate = np.linalg.norm(positions, axis=1)
    p99 = float(np.percentile(rate, 99))
    if p99 > MAX_SPEED_M_S:
        yield ep.finding(
            "command",
            "position_scale",
            "severe",
            p99,
            f"commands imply {p99:.3g} m/s (99th percentile, one command per "
            f"{period / 1e6:.1f} ms) after converting from the declared {unit}; "
            f"no arm moves faster than {MAX_SPEED_M_S} m/s: the unit is too large "
            "(millimetres or centimetres declared as metres?)",
        )


def check_state_units(ep: EpisodeData) -> Iterator[Finding]:
    """The state's units: angles beyond a turn and positions beyond the workspace after the
    declared conversion (the kinds declared in state.dim_kinds, or else those of the command
    dimensions each state dimension pairs with); and, against an absolute command on the
    paired dimensions, a scale that differs by more than 20x (degrees against radians is
    57x, millimetres against metres 1000x)."""
    convention = json.loads(ep.row.get("state_convention") or "{}")
    state = ep.matrix("state")
    state = state[np.isfinite(state).all(axis=1)]
    if not len(state):
        return
    kinds, declared = convention.get("dim_kinds"), True
    pairs = paired_dims(ep)
    if kinds is None:
        declared, command_kinds = False, ep.kinds()
        kinds = ["other"] * state.shape[1]
        for i, j, _ in pairs:
            kinds[j] = command_kinds[i]
    units = (
        f"the declared {convention.get('angle_unit', 'rad')} / "
        f"{convention.get('position_unit', 'm')}"
        if declared
        else "no declared state units (kinds taken from the paired command dimensions)"
    )
    for kind, limit, unit, what in (
        ("angle", 2 * np.pi + 0.5, "rad", "degrees: declare state.units.angle: deg"),
        ("position", MAX_ABS_POSITION_M, "m", "millimetres: declare state.units.position"),
    ):
        dims = [j for j, k in enumerate(kinds) if k == kind]
        if not dims:
            continue
        p99 = float(np.percentile(np.abs(state[:, dims]), 99))
        if p99 > limit:
            yield ep.finding(
                "state",
                "state_units",
                "severe",
                p99,
                f"state {kind}s reach {p99:.3g} {unit} (99th percentile) with {units}: "
                f"they look like {what} with state.dim_kinds",
            )
            return
    if not pairs or ep.convention["space"] not in ("joint_position", "eef_pose_absolute"):
        return
    command = ep.matrix("command")
    command = command[np.isfinite(command).all(axis=1)]
    ratios = [
        np.ptp(state[:, j]) / np.ptp(command[:, i])
        for i, j, _ in pairs
        if len(command) and np.ptp(command[:, i]) > 0 and np.ptp(state[:, j]) > 0
    ]
    if ratios and not 1 / 20 <= (ratio := float(np.median(ratios))) <= 20:
        yield ep.finding(
            "state",
            "state_units",
            "severe",
            ratio,
            f"the state moves {ratio:.3g}x as far as the absolute command on the paired "
            f"dimensions ({', '.join(name for *_, name in pairs)}): state and command are in "
            "different units (degrees / radians is 57x, millimetres / metres 1000x)",
        )


_AXIS = re.compile(r"(?:^|[._\[])(x|y|z)\]?$")


def paired_dims(ep: EpisodeData) -> list[tuple[int, int, str]]:
    """(command dim, state dim, name) pairs to compare: joints by name, end-effector
    positions by axis name (x, y, z); none without a command."""
    if not ep.has_command:
        return []
    kinds, state_names = ep.kinds(), list(ep.row["state_names"])
    command_names = list(ep.row["command_names"])
    if ep.convention["space"].startswith("joint"):
        return [
            (i, state_names.index(n), n)
            for i, n in enumerate(command_names)
            if n in state_names and kinds[i] == "angle"
        ]
    axes = {m.group(1): j for j, n in enumerate(state_names) if (m := _AXIS.search(n))}
    positions = [i for i, k in enumerate(kinds) if k == "position"][:3]
    return [(i, axes[a], a) for i, a in zip(positions, "xyz", strict=False) if a in axes]


def check_action_semantics(ep: EpisodeData) -> Iterator[Finding]:
    """Absolute vs delta, and measured displacement, on synchronous sources (one command
    per step), comparing each command with the state it was followed by."""
    pairs = paired_dims(ep)
    period, times = ep.row.get("command_period_ns"), ep.column("timestamp_ns")
    if not pairs or not period or len(times) < 6:
        return
    step = float(np.median(np.diff(times)))
    if abs(period - step) > 0.1 * step:
        yield ep.finding(
            "command",
            "action_semantics",
            "info",
            None,
            f"one command per {period / 1e6:.1f} ms against steps of "
            f"{step / 1e6:.1f} ms: not synchronous, semantics not compared",
        )
        return
    command, state = ep.matrix("command"), ep.matrix("state")
    c = command[:-1, [i for i, _, _ in pairs]]
    s_next = state[1:, [j for _, j, _ in pairs]]
    delta = s_next - state[:-1, [j for _, j, _ in pairs]]
    corr_abs = np.nanmean([_corr(c[:, d], s_next[:, d]) for d in range(c.shape[1])])
    corr_delta = np.nanmean([_corr(c[:, d], delta[:, d]) for d in range(c.shape[1])])
    delta_declared = ep.convention["space"] in (
        "joint_delta",
        "eef_pose_delta",
        "joint_velocity",
        "eef_twist",
    )
    names = ", ".join(name for *_, name in pairs)
    yield ep.finding(
        "command",
        "action_semantics",
        "info",
        corr_delta,
        f"r(command, next state) = {corr_abs:.2f}, r(command, state change) = "
        f"{corr_delta:.2f} over {len(c)} steps ({names})",
    )
    keep = np.isfinite(c).all(axis=1) & np.isfinite(delta).all(axis=1)
    if keep.sum() >= 5 and delta_declared:
        residual = np.median(np.abs(c[keep] - delta[keep]))
        scale = np.median(np.abs(delta[keep])) or 1e-12
        if corr_delta > 0.99 and residual / scale < 0.05:
            yield ep.finding(
                "command",
                "measured_displacement",
                "severe",
                residual / scale,
                f"commands equal state[t+1] - state[t] within noise (r = "
                f"{corr_delta:.3f}, median residual {residual / scale:.1%} of the "
                "motion): they are measured displacement, action semantics unknown",
            )
    if delta_declared and corr_abs > 0.9 and corr_abs > corr_delta + 0.3:
        yield ep.finding(
            "command",
            "absolute_vs_delta",
            "severe",
            corr_abs,
            f"declared {ep.convention['space']}, but commands follow the next state "
            f"(r = {corr_abs:.2f}) rather than its change (r = {corr_delta:.2f}): "
            "they look absolute",
        )
    if not delta_declared and corr_delta > corr_abs + 0.3 and corr_abs < 0.5:
        yield ep.finding(
            "command",
            "absolute_vs_delta",
            "severe",
            corr_delta,
            f"declared {ep.convention['space']}, but commands follow the state's "
            f"change (r = {corr_delta:.2f}) rather than the state (r = "
            f"{corr_abs:.2f}): they look like deltas",
        )


def check_command_is_state(ep: EpisodeData) -> Iterator[Finding]:
    """An absolute arm command that equals the measured state at the same step (within 0.5 %
    of the motion) is the state logged as a command: a controller's command leads its state.
    (The gripper's twin check is gripper_command_is_state.)"""
    pairs = paired_dims(ep)
    if ep.convention["space"] not in ("joint_position", "eef_pose_absolute") or not pairs:
        return
    command = ep.matrix("command")[:, [i for i, _, _ in pairs]]
    state = ep.matrix("state")[:, [j for _, j, _ in pairs]]
    keep = np.isfinite(command).all(axis=1) & np.isfinite(state).all(axis=1)
    if keep.sum() < 5:
        return
    motion = np.ptp(state[keep], axis=0)
    if not (motion > 0).all():
        return
    residual = float(np.max(np.median(np.abs(command[keep] - state[keep]), axis=0) / motion))
    if residual < 0.005:
        yield ep.finding(
            "command",
            "command_is_state",
            "severe",
            residual,
            f"the command equals the measured state at the same step (median |difference| "
            f"{residual:.2%} of the motion on {', '.join(n for *_, n in pairs)}): it is the "
            "state logged as a command, action semantics unknown",
        )


def check_command_timing(ep: EpisodeData) -> Iterator[Finding]:
    """When the state moves relative to the command that should cause it: the lag k (in steps,
    up to 1 s either way) that best correlates the command's change at t (absolute commands;
    the command itself for deltas and velocities) with the state's change from t + k to
    t + k + 1. A controller's motion follows its command (k >= 0); a best k < 0 that clearly
    beats every k >= 0 means the command was logged after the motion it caused."""
    pairs, times = paired_dims(ep), ep.column("timestamp_ns")
    if not pairs or len(times) < 12:
        return
    step = float(np.median(np.diff(times)))
    command = ep.matrix("command")[:, [i for i, _, _ in pairs]]
    state = ep.matrix("state")[:, [j for _, j, _ in pairs]]
    absolute = ep.convention["space"] in ("joint_position", "eef_pose_absolute")
    # lag 0: an absolute command's change over (t-1, t] against the motion over (t-1, t]; a
    # delta or velocity command sent at t against the motion over (t, t+1]
    cause = np.diff(command, axis=0, prepend=np.nan) if absolute else command
    motion = np.diff(state, axis=0, prepend=np.nan)
    if not absolute:
        motion = np.roll(motion, -1, axis=0)
        motion[-1] = np.nan
    reach = int(min(10, max(1, round(1e9 / step)), len(times) // 4))

    def corr(k: int) -> float:
        a, b = (cause[: len(cause) - k], motion[k:]) if k >= 0 else (cause[-k:], motion[:k])
        return float(np.nanmean([_corr(a[:, d], b[:, d]) for d in range(a.shape[1])]))

    lags = {k: corr(k) for k in range(-reach, reach + 1)}
    finite = {k: r for k, r in lags.items() if np.isfinite(r)}
    if not finite:
        return
    best = max(finite, key=finite.get)
    lead_ms = best * step / 1e6
    at_zero = finite.get(0, float("nan"))
    # two steps and 150 ms at least: stamping latency and one-step jitter are not a lag
    if best <= -2 and lead_ms <= -150 and finite[best] >= 0.5 and not finite[best] < at_zero + 0.05:
        yield ep.finding(
            "command",
            "command_lags_state",
            "severe",
            -lead_ms,
            f"the state moves {-lead_ms:.0f} ms before the command that should cause it "
            f"(r = {finite[best]:.2f} at {best} steps, {at_zero:.2f} at 0): the commands are "
            "logged late, or record the motion, not what was sent",
        )
    else:
        yield ep.finding(
            "command",
            "command_timing",
            "info",
            lead_ms,
            f"the state's motion follows the command by {best} steps ({lead_ms:.0f} ms, r = "
            f"{finite[best]:.2f})",
        )


def check_timestamps(ep: EpisodeData) -> Iterator[Finding]:
    """Gaps and jitter of every stream's own stamps (summarized at restore)."""
    for stream in ep.row["streams"]:
        median = stream["interval_median_ns"]
        if stream["messages"] < 5 or not median:
            continue
        field = stream["role"]
        if stream["gaps"]:
            yield ep.finding(
                field,
                "timestamp_gap",
                "warning",
                stream["max_interval_ns"] / 1e6,
                f"{stream['gaps']} gaps longer than 2.5x the median interval "
                f"({median / 1e6:.1f} ms) on {stream['topic']}; the longest is "
                f"{stream['max_interval_ns'] / 1e6:.1f} ms",
            )
        jitter = 1.4826 * stream["interval_mad_ns"] / median  # robust std / median
        if jitter > 0.25:
            yield ep.finding(
                field,
                "timestamp_jitter",
                "warning",
                jitter,
                f"interval jitter is {jitter:.0%} of the median interval "
                f"({median / 1e6:.1f} ms) on {stream['topic']}",
            )


HEADER_AHEAD_NS = 50_000_000  # a message is not stamped after it was received
HEADER_BEHIND_NS = 1_000_000_000  # no transport latency is this large


def check_clock_skew(ep: EpisodeData) -> Iterator[Finding]:
    """Each stream's header stamps against the recorder's receive times (median header -
    receive, plus the declared offset_ms): a header ahead of its own receipt, or more than
    1 s behind it, comes from another clock. Severe where the stream is stamped by its header
    (its steps are misaligned with the other streams); a warning where it is not."""
    for stream in ep.row["streams"]:
        measured = stream.get("header_offset_ns")
        if measured is None:
            continue
        by_header = stream["stamp_source"] == "header"
        declared = stream.get("stamp_offset_ns") or 0
        offset = measured + (declared if by_header else 0)
        if -HEADER_BEHIND_NS <= offset <= HEADER_AHEAD_NS:
            continue
        where = "ahead of" if offset > 0 else "behind"
        yield ep.finding(
            stream["role"].replace("camera:", "camera_"),
            "clock_skew",
            "severe" if by_header else "warning",
            offset / 1e9,
            f"header stamps of {stream['topic']} are {abs(offset) / 1e9:.3g} s {where} the "
            f"recorder's receive times (median over {stream['messages']} messages"
            + (f", after the declared offset of {declared / 1e6:g} ms" if declared else "")
            + "): another clock; "
            + (
                "its steps are misaligned with the other streams (declare its offset_ms, or "
                "stamp: receive)"
                if by_header
                else "the stream is stamped on receipt, so alignment is not affected"
            ),
        )


def _identical_runs(frames: list, stamps: list) -> list[tuple[int, int]]:
    """(first, last) step of every run of new messages (new stamps) with the same bytes."""
    runs, start, previous = [], None, None
    for i, (frame, stamp) in enumerate(zip(frames, stamps, strict=True)):
        key = None if frame is None else (hashlib.blake2b(frame, digest_size=16).digest(), stamp)
        same = key is not None and previous is not None and key[0] == previous[0]
        if same and key[1] != previous[1]:
            start = i - 1 if start is None else start
        elif not same or key[1] != previous[1]:
            if start is not None:
                runs.append((start, i - 1))
            start = None
        previous = key
    if start is not None:
        runs.append((start, len(frames) - 1))
    return runs


FROZEN_MOTION = 0.1  # of the episode's own state range


def check_frozen(ep: EpisodeData) -> Iterator[Finding]:
    """A camera repeating its last frame while the robot moves is frozen, over the time range
    of the repeated frames; identical frames while the robot is (nearly) at rest are only
    reported. Moving means covering at least 10 % of the episode's own range of some state
    dimension, whatever its unit: a noise-free rendered camera on which the arm moves by
    millimetres (sub-pixel) is not frozen."""
    times = ep.column("timestamp_ns")
    step = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    state = ep.matrix("state")
    finite = state[np.isfinite(state).all(axis=1)]
    scale = np.ptp(finite, axis=0) if len(finite) else np.zeros(state.shape[1])
    for column in ep.steps.columns:
        if not column.startswith("camera_") or column.endswith("_stamp_ns"):
            continue
        frames = ep.steps[column].to_list()
        stamps = ep.steps[f"{column}_stamp_ns"].to_list()
        for first, last in _identical_runs(frames, stamps):
            seconds = (last - first) * step / 1e9
            if last - first < 4 or seconds < 0.5:
                continue
            run = state[first : last + 1]
            run = run[np.isfinite(run).all(axis=1)]
            share = np.ptp(run, axis=0) / np.where(scale > 0, scale, np.inf) if len(run) else [0]
            moved = float(np.max(share))
            moving = moved >= FROZEN_MOTION
            yield ep.finding(
                column,
                "frozen_stream",
                "severe" if moving else "info",
                seconds,
                f"{last - first + 1} consecutive new frames are byte-identical ({seconds:.1f} "
                f"s) while the state covers {moved:.0%} of its episode range: the camera is "
                "frozen"
                if moving
                else f"{last - first + 1} consecutive new frames are byte-identical "
                f"({seconds:.1f} s) while the state covers {moved:.0%} of its episode range "
                "(at rest: a static scene, or frozen)",
                (int(times[first]), int(times[last])),
            )
    if len(finite) > 10 and np.ptp(finite, axis=0).max() == 0:
        yield ep.finding(
            "state",
            "frozen_stream",
            "severe",
            float(len(finite)),
            f"all {len(finite)} state vectors are identical: the state stream is frozen",
        )


def check_quaternion_norm(ep: EpisodeData) -> Iterator[Finding]:
    low, high = ep.row.get("rotation_norm_min"), ep.row.get("rotation_norm_max")
    if low is None or high is None:
        return
    worst = max(abs(1 - low), abs(high - 1))
    if worst > 0.01:
        yield ep.finding(
            "command",
            "quaternion_norm",
            "severe",
            worst,
            f"raw command quaternions have norms {low:.3g} .. {high:.3g}, not 1: "
            f"wrong component order or not a {ep.convention['rotation']}",
        )


def check_invalid_share(ep: EpisodeData) -> Iterator[Finding]:
    share = 1.0 - ep.row["num_valid_steps"] / max(1, ep.row["num_steps"])
    if share > 0.2:
        reasons = ep.steps["invalid_reason"].drop_nulls().str.replace(r" \(.*", "")
        common = reasons.value_counts(sort=True).head(1).rows()
        yield ep.finding(
            "steps",
            "invalid_steps",
            "warning",
            share,
            f"{share:.0%} of steps are invalid, mostly {common[0][0]!r}",
        )


CHECKS: dict[str, Callable[[EpisodeData], Iterator[Finding]]] = {
    "finite": check_finite,
    "gripper_range": check_gripper_range,
    "gripper_agreement": check_gripper_agreement,
    "angle_units": check_angle_units,
    "position_scale": check_position_scale,
    "state_units": check_state_units,
    "action_semantics": check_action_semantics,
    "command_is_state": check_command_is_state,
    "command_timing": check_command_timing,
    "timestamps": check_timestamps,
    "clock_skew": check_clock_skew,
    "frozen": check_frozen,
    "quaternion_norm": check_quaternion_norm,
    "invalid_steps": check_invalid_share,
}


# checks that test the command (or the gripper command): skipped for a passive recording
COMMAND_CHECKS = (
    "gripper_range",
    "gripper_agreement",
    "angle_units",
    "position_scale",
    "action_semantics",
    "command_is_state",
    "command_timing",
    "quaternion_norm",
)


def episode_findings(ep: EpisodeData) -> Iterator[Finding]:
    """Every check on one episode; a passive recording gets the checks that need no command
    and one info finding saying that no command was logged."""
    if not ep.has_command:
        yield ep.finding(
            "command",
            "no_command",
            "info",
            None,
            "no command logged (a passive recording: the source config has no command "
            f"section): {', '.join(COMMAND_CHECKS)} not run; the label stage masks the action "
            "losses (no_command_logged)",
        )
    for name, check in CHECKS.items():
        if ep.has_command or name not in COMMAND_CHECKS:
            yield from check(ep)


def quarantine_findings(dataset: Path) -> Iterator[Finding]:
    """Inputs the restore rejected for reasons an audit reports (non-monotonic stamps)."""
    path = dataset / "quarantine.parquet"
    if not path.exists():
        return
    source = read_manifest(dataset)["config"]["source"]
    for row in pl.read_parquet(path).iter_rows(named=True):
        if "not monotonic" in row["reason"]:
            yield Finding(
                source,
                None,
                row["topic"] or "",
                "timestamp_monotonic",
                "severe",
                None,
                f"{row['input_path']}: {row['reason']}",
            )


def audit_dataset(
    dataset: Path,
    progress: Callable[[int, int], None] | None = None,
    engine: Engine | None = None,
    parents_per_item: int = 16,
) -> list[Finding]:
    """Run every check on every episode of a restored dataset. Work items are blocks of
    ``parents_per_item`` episodes (:func:`fierce_data.dataset.shards.step_blocks`), run in
    this process or on ``engine``; the findings are the same, in the same order, on any.
    The dataset is verified against its manifest first (VerifyError naming a changed file)."""
    read_manifest(dataset)
    episodes = pl.read_parquet(dataset / "*" / "episodes.parquet")
    rows = {row["parent_id"]: row for row in episodes.iter_rows(named=True)}
    jobs = [
        (block, [rows[p] for p in block.parents if p in rows])
        for split in sorted(set(episodes["split"]))
        for block in step_blocks(dataset, split, parents_per_item)
    ]
    results = map_ordered(engine, _audit_block, jobs)
    per_block, done = [], 0
    for found, count in results:
        per_block.extend(found)
        done += count
        if progress:
            progress(done, len(rows))
    findings = list(quarantine_findings(dataset)) + per_block
    findings += list(source_findings(findings))
    return sorted(findings, key=lambda f: (f.source, f.parent_id or "", f.check, f.field))


def _audit_block(job: tuple[StepBlock, list[dict]]) -> tuple[list[Finding], int]:
    """The findings of one block's episodes, and how many it checked."""
    block, episode_rows = job
    rows = {row["parent_id"]: row for row in episode_rows}
    found = []
    for parent, steps in block.episodes():
        if parent in rows:
            found.extend(episode_findings(EpisodeData.of(rows[parent], steps)))
    return found, len(rows)


def source_findings(findings: list[Finding]) -> Iterator[Finding]:
    """Conventions belong to a source: per-episode evidence too weak to flag alone (noisy
    episodes) is pooled. A source whose episodes' gripper agreement is negative in the
    median is flagged as a whole (parent_id null)."""
    by_source: dict[str, list[float]] = {}
    for f in findings:
        if f.check == "gripper_agreement" and f.value is not None:
            by_source.setdefault(f.source, []).append(f.value)
    for source, values in sorted(by_source.items()):
        median = float(np.median(values))
        if len(values) >= 3 and median < -0.2:
            yield Finding(
                source,
                None,
                "gripper_command",
                "gripper_agreement",
                "severe",
                median,
                f"across {len(values)} episodes with gripper motion the command and "
                f"the measured gripper anti-correlate (median r = {median:.2f}): the "
                "source's declared gripper convention looks inverted",
            )


def findings_table(findings: list[Finding]) -> pa.Table:
    return pa.Table.from_pylist([asdict(f) for f in findings], schema=FINDING_SCHEMA)
