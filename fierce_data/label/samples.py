"""How the samples of one trajectory are cut, and where every mask rule is applied to them.

A *sample* is one observation window of one camera view of one trajectory, with the targets
and the per-loss masks of :mod:`fierce_data.label.rules` (columns in
:mod:`fierce_data.label.schema`). Kinds (``sample_kind``):

* ``window`` - anchored at a decision step t: ``window`` frames ending at t, the chunk A_t
  known at t with its realized length, b_t, the frame at t+H, the verified outcome as a
  failure target with its episode-normalized weight, and the same-state branch pairs at t
  (a passive recording, with no command logged, has no decisions and no chunk: its windows
  are anchored at every valid step, their action losses masked; a recording without a camera
  has windows without frames, their dynamics masked);
* ``trajectory`` - ``preference_frames`` frames spread over the whole trajectory (first and
  last included), the unit that preference pairs compare;
* ``rewound`` / ``reversed`` / ``instruction_mismatch`` - derived from a successful
  trajectory (frames forward then back, backwards, or another task's instruction): they
  supervise preference only.
"""

from __future__ import annotations

import random
from collections import defaultdict

import numpy as np

from ..restore.canonical import CommandLayout
from .pairs import PairPlan
from .rules import (
    ACTION_LOSSES,
    DOUBTS,
    LOSSES,
    AuditMasks,
    LabelConfig,
    command_logged,
    convention_of,
    failure_reason,
    progress_targets,
)
from .schema import REASON_SEPARATOR, sample_id
from .trajectories import NO_VIEW, Trajectory

PREFERENCE_FRAMES = 8  # frames of a trajectory sample (and of the samples derived from it)


def _derived_order(n: int, kind: str, rng: random.Random) -> list[int]:
    """Frame indices of a derived video of an n-frame trajectory: rewound goes forward to a
    point in its second half and back to a point in its first half (Robometer's start <
    end < middle); reversed runs backwards."""
    if kind == "reversed":
        return list(range(n - 1, -1, -1))
    if kind == "rewound" and n >= 3:
        middle = rng.randint(max(1, n // 2), n - 1)
        end = rng.randint(0, middle - 1)
        return list(range(0, middle + 1)) + list(range(middle - 1, end - 1, -1))
    return list(range(n))


def _spread(order: list[int], count: int) -> list[int]:
    """``count`` entries of ``order`` evenly spaced, first, last and the latest frame (the
    turning point of a rewound video) included."""
    if len(order) <= count:
        return list(order)
    picks = set(np.rint(np.linspace(0, len(order) - 1, count)).astype(int).tolist())
    turn = int(np.argmax(order))
    if turn not in picks:
        inner = sorted(picks - {0, len(order) - 1}, key=lambda i: (abs(i - turn), i))
        picks = (picks - {inner[0]}) | {turn}
    return [order[i] for i in sorted(picks)]


def _frame_of_step(traj: Trajectory, step: int, start: int) -> bytes | None:
    """The first frame from ``start`` on that shows parent step ``step``, as long as the
    steps run forward (a rewound video's backward run shows no future)."""
    steps = traj.steps[start:]
    turns = np.flatnonzero(np.diff(steps) < 0)
    if len(turns):
        steps = steps[: turns[0] + 1]
    i = int(np.searchsorted(steps, step))
    return traj.frames[start + i] if i < len(steps) and steps[i] == step else None


def _step_inputs(traj: Trajectory) -> tuple[list | None, list | None]:
    """The parent's proprio state q and executed command per step as lists (None: no parent
    steps; commands None for a passive recording, which logged none). q is the canonical state
    followed, where the episode logs one, by the gripper's closedness (0 open, 1 closed); a
    step where either is unknown has no q."""
    if traj.step_rows is None:
        return None, None
    states = traj.step_rows["state"].to_list()
    if "gripper_state" in traj.step_rows.columns:
        grip = traj.step_rows["gripper_state"].to_list()
        states = [
            None if s is None or g is None else [*s, g] for s, g in zip(states, grip, strict=True)
        ]
    logged = command_logged(traj.episode) and "command" in traj.step_rows.columns
    return states, traj.step_rows["command"].to_list() if logged else None


def _frame_at(traj: Trajectory, index: int) -> tuple[int, bytes | None]:
    """The frame at ``index``, or the latest earlier one when that step has none."""
    latest = int(traj.latest_frames[index])
    return (latest, traj.frames[latest]) if latest >= 0 else (index, None)


class SampleBuilder:
    """Cuts the samples of one trajectory; state shared across trajectories (audit masks,
    reference policies, ranking pairs, the pair plan) is given once."""

    def __init__(
        self,
        config: LabelConfig,
        audit: AuditMasks,
        reference: dict[str, tuple[str, int]],
        ranking: dict[tuple[str, int], list[dict]],
        plan: PairPlan,
    ):
        self.config, self.audit, self.reference = config, audit, reference
        self.ranking, self.plan = ranking, plan
        self._by_parent: tuple[dict, dict] | None = None  # built by the first for_item

    def for_item(self, parents: list[str], trajectories: list[str]) -> SampleBuilder:
        """A builder with only the state these parents' and trajectories' samples read:
        what one work item of the label stage carries to its worker."""
        if self._by_parent is None:  # indexed once, so an item costs its own parents only
            audit: dict = defaultdict(dict)
            for key, value in self.audit.by_parent.items():
                audit[key[1]][key] = value  # parent None: the source's findings
            ranking: dict = defaultdict(dict)
            for key, value in self.ranking.items():
                ranking[key[0]][key] = value
            self._by_parent = (audit, ranking)
        audit, ranking = self._by_parent
        masks = dict(audit.get(None, {}))
        for parent in parents:
            masks.update(audit.get(parent, {}))
        pairs = {k: v for parent in parents for k, v in ranking.get(parent, {}).items()}
        plan = self.plan.for_trajectories(trajectories)
        return SampleBuilder(self.config, AuditMasks(masks), self.reference, pairs, plan)

    def samples(self, traj: Trajectory) -> list[dict]:
        self._states, self._commands = _step_inputs(traj)
        rows = self._windows(traj) + self._trajectory_samples(traj)
        for row in rows:
            if row["mask_preference"] and row["sample_id"] not in self.plan.members:
                self._mask(row, "preference", "no_preference_pair")
            if not command_logged(traj.episode):  # a passive recording: every sample
                for loss in ACTION_LOSSES:
                    self._mask(row, loss, "no_command_logged")
            if traj.view == NO_VIEW:  # a recording without a camera: every sample
                self._mask(row, "dynamics", "no_camera_logged")
        return rows

    # -- common parts ---------------------------------------------------------------
    def _base(self, traj: Trajectory, kind: str, anchor: int, order: list[int]) -> dict:
        used, frames = [], []
        for i in order:
            j, frame = _frame_at(traj, i)
            used.append(j)
            frames.append(frame)
        steps = [int(traj.steps[i]) if traj.steps[i] >= 0 else None for i in used]
        ep = traj.episode or {}
        return {
            "sample_id": sample_id(traj.trajectory_id, traj.view, kind, anchor),
            "sample_kind": kind,
            "parent_id": traj.parent_id,
            "trajectory_id": traj.trajectory_id,
            "split": traj.split,
            "source": traj.source,
            "data_source": traj.data_source,
            "task": traj.task,
            "view": traj.view,
            "anchor_frame": int(order[-1]) if kind == "window" else anchor,
            "anchor_step": steps[-1] if kind == "window" else None,
            "timestamp_ns": int(traj.timestamps_ns[order[-1]]),
            "episode_start_ns": int(traj.timestamps_ns[0]),
            "episode_end_ns": int(traj.timestamps_ns[-1]),
            "window_frames": used,
            "window_steps": steps,
            "window_states": self._window_states(steps),
            "frames": frames,
            "t_max_steps": ep.get("t_max_steps"),
            "outcome": ep.get("outcome"),
            "termination": ep.get("termination"),
            "policy_id": ep.get("policy_id"),
            "collection_round": ep.get("collection_round"),
            "match_confidence": traj.match_confidence,
            **{f"mask_{loss}": 1 for loss in LOSSES},
            **{f"reason_{loss}": None for loss in LOSSES},
        }

    @staticmethod
    def _mask(row: dict, loss: str, reason: str) -> None:
        """Mask ``loss`` and add ``reason`` to its reasons (``code;code``, in the order the
        rules found them): one reason never hides another."""
        row[f"mask_{loss}"] = 0
        reasons = row[f"reason_{loss}"]
        if reasons is None:
            row[f"reason_{loss}"] = reason
        elif reason not in reasons.split(REASON_SEPARATOR):
            row[f"reason_{loss}"] = f"{reasons}{REASON_SEPARATOR}{reason}"

    def _progress(self, traj: Trajectory, row: dict, indices: list[int]) -> None:
        if traj.quality != "successful" and traj.partial_success is None:
            self._mask(row, "progress", "not_successful")
            return
        frames, indices = traj.num_frames, np.asarray(indices)
        if "video_rewound" in traj.doubts and traj.step_rows is not None:
            frames, indices = len(traj.step_rows), traj.steps[indices]  # the steps shown
        targets, known = progress_targets(
            frames,
            indices,
            self.config.success_cutoff.get(traj.source),
            traj.partial_success,
        )
        row["progress_targets"] = [
            float(t) if k else None for t, k in zip(targets, known, strict=True)
        ]
        row["progress_target"] = row["progress_targets"][-1]
        if row["progress_target"] is None:
            self._mask(row, "progress", "partial_success_not_final")

    def _audit(self, traj: Trajectory, row: dict) -> None:
        """Mask what the severe audit findings in the sample's time span take away: its
        window's frames up to the end of its chunk (t + H periods) for a decision window,
        the whole trajectory otherwise."""
        times = traj.timestamps_ns
        if row["sample_kind"] == "window":
            ep = traj.episode or {}
            period = (ep.get("command_period_ns") or self._step_period(traj)) if ep else 0
            start = int(times[min(row["window_frames"])])
            span = (start, row["timestamp_ns"] + (ep.get("horizon") or 0) * period)
        else:
            span = (int(times[0]), int(times[-1]))
        for loss, reasons in sorted(
            self.audit.masked(traj.source, traj.parent_id, traj.view, span).items()
        ):
            for reason in reasons:
                self._mask(row, loss, reason)

    # -- decision windows -----------------------------------------------------------
    def _anchors(self, traj: Trajectory) -> list[int]:
        """Frames to anchor windows at: every anchor_stride-th decision (every frame of an
        action-free video, every valid step of a passive recording, which has no decisions),
        plus every frame at a branch state."""
        if traj.step_rows is None:
            return list(range(0, traj.num_frames, self.config.anchor_stride))
        valid = traj.step_rows["valid"].to_numpy()
        decision = (
            traj.step_rows["decision"].to_numpy()
            if command_logged(traj.episode)
            else np.ones(len(valid), dtype=bool)
        )
        frames = [i for i in range(traj.num_frames) if traj.steps[i] >= 0]
        decisions = [i for i in frames if decision[traj.steps[i]] and valid[traj.steps[i]]]
        chosen = set(decisions[:: self.config.anchor_stride])
        chosen |= {i for i in frames if (traj.parent_id, int(traj.steps[i])) in self.ranking}
        return sorted(chosen)

    def _windows(self, traj: Trajectory) -> list[dict]:
        config, rows = self.config, []
        anchors = self._anchors(traj)
        queries = []
        for a in anchors:
            order = [max(0, a - k * config.window_stride) for k in range(config.window - 1, -1, -1)]
            row = self._base(traj, "window", a, order)
            self._audit(traj, row)
            step = traj.steps[a]
            if traj.step_rows is not None and step >= 0 and not traj.step_rows["valid"][int(step)]:
                for loss in LOSSES:
                    self._mask(row, loss, "invalid_step")
            self._progress(traj, row, order)
            if traj.step_rows is None or step < 0:
                for loss in ACTION_LOSSES:
                    self._mask(row, loss, "parent_unmatched")
            else:
                self._action_labels(traj, row, a)
            if step >= 0 and "video_mirrored" not in traj.doubts:  # not its actions (DOUBTS)
                self._past_commands(traj, row, int(step))
            self._doubts(traj, row, order)
            if row["mask_failure"]:
                queries.append(row)
            rows.append(row)
        for row in queries:  # episode normalization of the failure loss (eq. failure_loss)
            row["failure_weight"] = 1.0 / (len(queries) * traj.view_count)
        return rows

    def _window_states(self, steps: list[int | None]) -> list | None:
        """The parent's state at each window frame's step (None where unknown)."""
        if self._states is None:
            return None
        return [None if s is None else self._states[s] for s in steps]

    def _past_commands(self, traj: Trajectory, row: dict, step: int) -> None:
        """a_{<t}: the commands executed at the H steps before ``step``, oldest first; the
        rows before the execution's first step are zeros, not counted in the length; a step
        whose command is unknown stays a null row."""
        dims = len(next((c for c in self._commands or () if c is not None), ()))
        if not dims:
            return
        horizon = int(traj.episode["horizon"])
        known = self._commands[max(0, step - horizon) : step]
        row["past_commands"] = [[0.0] * dims] * (horizon - len(known)) + known
        row["past_commands_length"] = len(known)

    def _doubts(self, traj: Trajectory, row: dict, order: list[int] | None = None) -> None:
        """Mask what a matched corpus video's marks make wrong (rules.DOUBTS); a rewound
        video's window whose frames do not run forward supervises nothing."""
        for code in traj.doubts:
            if code == "video_rewound" and order is not None:
                losses = () if traj.runs_forward(order[0], order[-1]) else LOSSES
            else:
                losses = DOUBTS[code]
            for loss in losses:
                self._mask(row, loss, code)

    def _action_labels(self, traj: Trajectory, row: dict, anchor: int) -> None:
        steps, ep = traj.step_rows, traj.episode
        assert steps is not None and ep is not None
        step = int(traj.steps[anchor])
        at = steps.row(step, named=True)
        horizon = int(ep["horizon"])
        row["horizon"], row["remaining_steps"] = horizon, at["remaining_steps"]
        if not command_logged(ep):  # a passive recording (masked in samples()): no chunk
            if reason := failure_reason(ep, self.reference):
                self._mask(row, "failure", reason)  # the outcome's reason is kept too
            return
        if not at["decision"] or at["chunk_planned"] is None or not at["chunk_length"]:
            for loss in ACTION_LOSSES:
                self._mask(row, loss, "no_chunk_at_t")
            if reason := failure_reason(ep, self.reference):
                self._mask(row, "failure", reason)  # the outcome's reason is kept too
            return
        # A_t: the rows planned at t (the step table pads a shorter chunk to H with NaN)
        row["chunk"] = at["chunk"][: at["chunk_planned"]]
        row["chunk_length"] = at["chunk_length"]
        period = ep.get("command_period_ns") or self._step_period(traj)
        row["chunk_end_ns"] = int(at["timestamp_ns"] + at["chunk_length"] * period)
        # dynamics: a fully executed prefix and the frame at t + H command periods
        if at["chunk_length"] < horizon:
            self._mask(row, "dynamics", "prefix_not_fully_executed")
        else:
            future = self._future_step(traj, step, horizon)
            frame = None
            if future is not None and steps["valid"][future]:
                frame = _frame_of_step(traj, future, anchor)
            if frame is None:
                self._mask(row, "dynamics", "no_future_frame")
            else:
                row["future_step"], row["future_frame"] = future, frame
                if self._states is not None:
                    row["future_state"] = self._states[future]
        reason = failure_reason(ep, self.reference)
        if traj.trajectory_id != traj.parent_id:
            # a matched corpus video: the parent's own views carry its outcome and branches
            for loss in ("failure", "ranking"):
                self._mask(row, loss, "counted_on_parent")
        elif reason:
            self._mask(row, "failure", reason)
        else:
            row["failure_target"] = float(1 - ep["outcome"])
        pairs = self.ranking.get((traj.parent_id, step))
        if not pairs:
            self._mask(row, "ranking", "no_same_state_branches")
        elif row["mask_ranking"]:
            layout = CommandLayout.from_convention(convention_of(ep))
            canonical = lambda chunk: layout.to_canonical(np.asarray(chunk)).tolist()  # noqa: E731
            row["ranking_chunks_plus"] = [canonical(p["chunk_plus"]) for p in pairs]
            row["ranking_chunks_minus"] = [canonical(p["chunk_minus"]) for p in pairs]
            row["ranking_success_plus"] = [p["success_rate_preferred"] for p in pairs]
            row["ranking_success_minus"] = [p["success_rate_other"] for p in pairs]

    @staticmethod
    def _step_period(traj: Trajectory) -> int:
        times = traj.step_rows["timestamp_ns"].to_numpy()
        return int(np.median(np.diff(times))) if len(times) > 1 else 0

    @staticmethod
    def _future_step(traj: Trajectory, step: int, horizon: int) -> int | None:
        """The step at t + H command periods (H steps when commands follow the steps)."""
        times = traj.step_rows["timestamp_ns"].to_numpy()
        period = traj.episode.get("command_period_ns")
        if not period or len(times) < 2:
            future = step + horizon
            return future if future < len(times) else None
        target = times[step] + horizon * period
        future = int(np.searchsorted(times, target))
        candidates = [i for i in (future - 1, future) if 0 <= i < len(times)]
        if not candidates:
            return None
        best = min(candidates, key=lambda i: abs(times[i] - target))
        half_step = float(np.median(np.diff(times))) / 2
        return best if abs(times[best] - target) <= half_step and best > step else None

    # -- whole-trajectory samples for preference --------------------------------------
    def _trajectory_samples(self, traj: Trajectory) -> list[dict]:
        forward = _spread(list(range(traj.num_frames)), PREFERENCE_FRAMES)
        row = self._base(traj, "trajectory", 0, forward)
        self._audit(traj, row)
        self._progress(traj, row, forward)
        for loss in ACTION_LOSSES:
            self._mask(row, loss, "not_a_decision")
        self._doubts(traj, row)
        rows = [row]
        rng = random.Random(f"{self.config.seed}:{traj.trajectory_id}:{traj.view}")
        for kind, task in self.plan.derived.get(traj.trajectory_id, {}).items():
            order = _spread(_derived_order(traj.num_frames, kind, rng), PREFERENCE_FRAMES)
            derived = self._base(traj, kind, 0, order)
            derived["task"] = task
            self._audit(traj, derived)
            for loss in LOSSES:
                if loss != "preference":
                    self._mask(derived, loss, "derived_preference_only")
            rows.append(derived)
        return rows
