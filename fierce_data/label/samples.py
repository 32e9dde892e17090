"""The label stage: restored episodes (and matched action-free videos) -> sample shards.

A *sample* is one observation window of one camera view of one trajectory, with the targets
and the per-loss masks of :mod:`fierce_data.label.rules`. Kinds (``sample_kind``):

* ``window`` - anchored at a decision step t: ``window`` frames ending at t, the chunk A_t
  known at t with its realized length, b_t, the frame at t+H, the verified outcome as a
  failure target with its episode-normalized weight, and the same-state branch pairs at t
  (a passive recording, with no command logged, has no decisions and no chunk: its windows
  are anchored at every valid step, their action losses masked);
* ``trajectory`` - ``preference_frames`` frames spread over the whole trajectory (first and
  last included), the unit that preference pairs compare;
* ``rewound`` / ``reversed`` / ``instruction_mismatch`` - derived from a successful
  trajectory (frames forward then back, backwards, or another task's instruction): they
  supervise preference only.

Preference pairs (``preferences.parquet``) name a chosen and a rejected sample of the same
split. Every sample of a parent has the parent's split (action-free videos take the split of
their matched parent, or their own parent-level split when unmatched).

Layout of a sample directory::

    manifest.json                 written last: label config, dataset it was built from, counts
    <split>/samples-NNNNN.parquet
    preferences.parquet
    matches.parquet               with a corpus: every match decision (fierce_data.match)
"""

from __future__ import annotations

import json
import random
import shutil
import uuid
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..dataset.output import OutputFiles, check_target, exclusive
from ..dataset.schema import SCHEMA_VERSION, SPLITS
from ..dataset.shards import (
    MANIFEST,
    ShardInfo,
    ShardWriter,
    StepBlock,
    atomic_write_json,
    step_blocks,
    table_info,
    write_table_atomic,
)
from ..dataset.split import normalize_task
from ..dataset.verify import ensure_verified, mark_verified, read_manifest
from ..engine import Engine, LocalEngine, map_ordered
from ..errors import FierceError
from ..match.matcher import match_table
from ..restore.canonical import CommandLayout
from .ranking import ranking_pairs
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
    reference_policies,
)
from .trajectories import Trajectory, TrajectoryInfo, episode_trajectories

Progress = Callable[[str, int, int], None]
MATCHES = "matches.parquet"  # the parent-match record of a labelled corpus
REASON_SEPARATOR = ";"  # reason_<loss> holds every reason that masked it: "code;code"

if TYPE_CHECKING:
    from .corpus import MatchedCorpus

SAMPLE_KINDS = ("window", "trajectory", "rewound", "reversed", "instruction_mismatch")
DERIVED_KINDS = ("rewound", "reversed", "instruction_mismatch")
PREFERENCE_FRAMES = 8
# the sample table's version: the dataset schema's, plus what the label stage added since
# 2: window_states and past_commands; 3: the window states hold the gripper; 4: future_state
SAMPLE_SCHEMA_VERSION = f"{SCHEMA_VERSION}+samples.4"

_chunk = pa.list_(pa.list_(pa.float32()))
SAMPLE_SCHEMA = pa.schema(
    [
        pa.field("sample_id", pa.string(), False),
        pa.field("sample_kind", pa.string(), False),
        pa.field("parent_id", pa.string(), False),
        pa.field("trajectory_id", pa.string(), False),
        pa.field("split", pa.string(), False),
        pa.field("source", pa.string(), False),
        pa.field("data_source", pa.string()),
        pa.field("task", pa.string()),
        pa.field("view", pa.string(), False),
        pa.field("anchor_frame", pa.int32(), False),  # index into the trajectory's frames
        pa.field("anchor_step", pa.int32()),  # parent step of the anchor (null: unmatched)
        pa.field("timestamp_ns", pa.int64()),
        pa.field("episode_start_ns", pa.int64()),  # the execution's first and last step
        pa.field("episode_end_ns", pa.int64()),
        pa.field("window_frames", pa.list_(pa.int32()), False),
        pa.field("window_steps", pa.list_(pa.int32())),
        pa.field("frames", pa.list_(pa.binary()), False),
        pa.field("progress_targets", pa.list_(pa.float32())),  # per frame, null = unknown
        pa.field("progress_target", pa.float32()),  # of the last frame
        pa.field("chunk", _chunk),
        pa.field("chunk_length", pa.int16()),
        pa.field("chunk_end_ns", pa.int64()),  # when the realized chunk ends (t + l periods)
        pa.field("horizon", pa.int16()),
        pa.field("remaining_steps", pa.int32()),  # b_t
        pa.field("t_max_steps", pa.int32()),
        pa.field("future_step", pa.int32()),
        pa.field("future_frame", pa.binary()),
        pa.field("future_state", pa.list_(pa.float32())),  # q at future_step (null: unknown)
        pa.field("outcome", pa.int8()),
        pa.field("termination", pa.string()),
        pa.field("policy_id", pa.string()),
        pa.field("collection_round", pa.int32()),
        pa.field("failure_target", pa.float32()),  # 1 - y
        pa.field("failure_weight", pa.float32()),  # 1 / (|T_tau| x views)
        pa.field("ranking_chunks_plus", pa.list_(_chunk)),
        pa.field("ranking_chunks_minus", pa.list_(_chunk)),
        pa.field("ranking_success_plus", pa.list_(pa.float32())),
        pa.field("ranking_success_minus", pa.list_(pa.float32())),
        pa.field("match_confidence", pa.float32()),
        # proprioception and past commands, inputs of E (h_t = (o<=t, q<=t, a<t)): the parent's
        # canonical state of the step each window frame shows (null: step or state unknown),
        # and the H executed commands before t, oldest first, zero rows in front where the
        # execution started later (null: no command logged, no parent steps)
        pa.field("window_states", pa.list_(pa.list_(pa.float32()))),
        pa.field("past_commands", _chunk),
        pa.field("past_commands_length", pa.int16()),
        *[pa.field(f"mask_{loss}", pa.int8(), False) for loss in LOSSES],
        *[pa.field(f"reason_{loss}", pa.string()) for loss in LOSSES],
    ],
    metadata={"fierce.table": "sample", "fierce.schema_version": SAMPLE_SCHEMA_VERSION},
)
PREFERENCE_SCHEMA = pa.schema(
    [
        pa.field("pair_id", pa.string(), False),
        pa.field("split", pa.string(), False),
        pa.field("pair_kind", pa.string(), False),
        pa.field("chosen_sample_id", pa.string(), False),
        pa.field("rejected_sample_id", pa.string(), False),
        pa.field("chosen_parent_id", pa.string(), False),
        pa.field("rejected_parent_id", pa.string(), False),
        pa.field("task", pa.string()),
        pa.field("margin", pa.float32()),
    ],
    metadata={"fierce.table": "preferences", "fierce.schema_version": SCHEMA_VERSION},
)
PAIR_KINDS = ("rewound", "reversed", "instruction_mismatch", "quality", "partial_success")


def sample_id(trajectory_id: str, view: str, kind: str, anchor: int) -> str:
    return f"{trajectory_id}|{view}|{kind}|{anchor}"


@dataclass
class PairPlan:
    """Preference pairs decided from trajectory metadata, before any frame is read, so
    each sample knows whether a pair uses it when it is written."""

    pairs: list[dict] = field(default_factory=list)
    members: set[str] = field(default_factory=set)
    derived: dict[str, dict[str, str | None]] = field(default_factory=dict)  # traj -> kind -> task
    skipped: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    by_trajectory: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))

    def for_trajectories(self, ids) -> PairPlan:
        """What the samples of these trajectories read of the plan (a work item's share)."""
        members = set().union(*(self.by_trajectory.get(t, ()) for t in ids))
        derived = {t: self.derived[t] for t in ids if t in self.derived}
        return PairPlan(members=members, derived=derived)

    def add(self, kind: str, split: str, task: str | None, chosen: tuple, rejected: tuple, margin):
        chosen_id, rejected_id = sample_id(*chosen[:4]), sample_id(*rejected[:4])
        self.pairs.append(
            {
                "pair_id": f"{kind}:{chosen_id}>{rejected_id}",
                "split": split,
                "pair_kind": kind,
                "chosen_sample_id": chosen_id,
                "rejected_sample_id": rejected_id,
                "chosen_parent_id": chosen[4],
                "rejected_parent_id": rejected[4],
                "task": task,
                "margin": margin,
            }
        )
        self.members.update((chosen_id, rejected_id))
        self.by_trajectory[chosen[0]].add(chosen_id)
        self.by_trajectory[rejected[0]].add(rejected_id)


def plan_pairs(infos: list[TrajectoryInfo], config: LabelConfig) -> PairPlan:
    """Rewound / reversed / instruction-mismatched copies of successful trajectories against
    their forward version; successful over suboptimal / failed trajectories of the same
    source, task and view; higher over lower partial success with a clear margin. Pairs never
    cross splits."""
    plan = PairPlan()
    rng = random.Random(config.seed)
    tasks_by_split: dict[str, list[str]] = defaultdict(list)
    for info in infos:
        if info.task and info.task not in tasks_by_split[info.split]:
            tasks_by_split[info.split].append(info.task)
    groups: dict[tuple, list[TrajectoryInfo]] = defaultdict(list)
    for info in infos:
        for view in info.views:
            groups[(info.split, info.source, normalize_task(info.task), view)].append(info)

    def ref(info: TrajectoryInfo, view: str, kind: str = "trajectory") -> tuple:
        return (info.trajectory_id, view, kind, 0, info.parent_id)

    for (split, _source, _task, view), members in sorted(groups.items()):
        members = sorted(members, key=lambda i: i.trajectory_id)
        for info in [i for i in members if _doubted(i)]:
            plan.skipped[f"{'+'.join(info.doubts)}: the corpus label is doubted"] += 1
        members = [i for i in members if not _doubted(i)]
        good = [i for i in members if i.quality == "successful" and _complete(i.partial_success)]
        for info in good:
            kinds = plan.derived.setdefault(info.trajectory_id, {})
            others = [t for t in tasks_by_split[split] if normalize_task(t) != _task]
            for kind in DERIVED_KINDS:
                task = info.task
                if kind == "instruction_mismatch":
                    if not others:
                        plan.skipped["instruction_mismatch: no other task in the split"] += 1
                        continue
                    task = rng.choice(others)
                kinds[kind] = task
                plan.add(kind, split, info.task, ref(info, view), ref(info, view, kind), None)
        worse = [i for i in members if i.quality in ("suboptimal", "failure")]
        for info in worse:
            if not good:
                plan.skipped["quality: no successful trajectory of the task in the split"] += 1
                continue
            best = rng.choice(good)
            plan.add("quality", split, info.task, ref(best, view), ref(info, view), None)
        partial = [i for i in members if i.partial_success is not None]
        for a in partial:
            for b in partial:
                margin = a.partial_success - b.partial_success
                if margin >= config.preference_margin:
                    plan.add("partial_success", split, a.task, ref(a, view), ref(b, view), margin)
    return plan


def _doubted(info: TrajectoryInfo) -> bool:
    """A matched corpus video whose marks take preference away (rules.DOUBTS)."""
    return any("preference" in DOUBTS[code] for code in info.doubts)


def _complete(partial_success: float | None) -> bool:
    """A successful trajectory without a partial-success value below 1."""
    return partial_success is None or abs(partial_success - 1.0) <= 1e-6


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


def _frame_at(frames: list[bytes | None], index: int) -> tuple[int, bytes | None]:
    """The frame at ``index``, or the latest earlier one when that step has none."""
    for i in range(index, -1, -1):
        if frames[i] is not None:
            return i, frames[i]
    return index, None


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
        return rows

    # -- common parts ---------------------------------------------------------------
    def _base(self, traj: Trajectory, kind: str, anchor: int, order: list[int]) -> dict:
        used, frames = [], []
        for i in order:
            j, frame = _frame_at(traj.frames, i)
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
        row["chunk"], row["chunk_length"] = at["chunk"], at["chunk_length"]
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


def _ranking_index(dataset: Path, confidence: float) -> tuple[dict, list[dict]]:
    """(parent_id, step) -> clearly ordered pairs with both chunks, from branches.parquet."""
    path = dataset / "branches.parquet"
    if not path.exists():
        return {}, []
    branches = pq.read_table(path)
    pairs, skipped = ranking_pairs(branches, confidence)
    chunks = {(r["branch_set"], r["candidate"]): r["chunk"] for r in branches.to_pylist()}
    index: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for pair in pairs.to_pylist():
        pair["chunk_plus"] = chunks[(pair["branch_set"], pair["preferred"])]
        pair["chunk_minus"] = chunks[(pair["branch_set"], pair["other"])]
        index[(pair["parent_id"], pair["step"])].append(pair)
    return dict(index), skipped


@dataclass
class LabelReport:
    out: str
    samples: dict[str, int]  # per split
    preference_pairs: int
    pairs_by_kind: dict[str, int]
    skipped_pairs: dict[str, int]
    ranking_sets_skipped: list[dict]
    reference_policy: dict[str, list]


def read_episodes(dataset: Path) -> dict[str, dict]:
    found = {}
    for split in SPLITS:
        path = dataset / split / "episodes.parquet"
        if path.exists():
            for row in pq.read_table(path).to_pylist():
                found[row["parent_id"]] = row
    return found


def label_dataset(
    dataset: Path,
    out: Path,
    config: LabelConfig | None = None,
    corpus: MatchedCorpus | None = None,
    progress: Progress | None = None,
    engine: Engine | None = None,
    parents_per_item: int = 8,
) -> LabelReport:
    """Write the sample shards of a restored (and audited) dataset. ``corpus`` adds the
    action-free videos of a matched corpus (:func:`fierce_data.label.corpus.match_for_labels`):
    a matched video is labelled right after its parent, with the parent's steps. Work items
    are blocks of ``parents_per_item`` parents (with their videos), cut in this process or on
    ``engine``; their tables are written in order, so the shards are the same bytes on any
    engine. One run at a time writes into ``out``
    (:func:`fierce_data.dataset.output.exclusive`), and never into a directory that holds
    something else (a dataset, someone's files)."""
    check_target(out, "samples")
    with exclusive(out):
        return _write_samples(
            dataset, out, config or LabelConfig(), corpus, progress, engine, parents_per_item
        )


@dataclass(frozen=True)
class _LabelItem:
    """One work item of the label stage: a block of a split's parents with their matched
    corpus videos, or a few corpus videos without a parent."""

    builder: SampleBuilder
    block: StepBlock | None
    episodes: dict[str, dict]
    attached: dict[str, list]  # parent id -> its matched videos, labelled right after it
    lone: tuple = ()  # unmatched videos
    spool: str | None = None  # a directory: the tables come back as an Arrow IPC file there
    # (local worker processes only: a Ray task may run on a node without this disk)


def _label_item(item: _LabelItem) -> tuple[list[pa.Table] | tuple[str, list[int]], int]:
    """The sample tables of one work item, one per trajectory in order, and how many
    trajectories it labelled. With ``item.spool`` (a worker process) the tables are written to
    an Arrow IPC file there and (its path, their row counts) come back instead: measured on a
    400-execution corpus, unpickling the returned tables was half the driver's time, where
    memory-mapping the file costs next to nothing."""
    tables, seen = _label_tables(item)
    if item.spool is None:
        return tables, seen
    path = Path(item.spool) / f"{uuid.uuid4().hex}.arrow"
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, SAMPLE_SCHEMA) as writer:
        for table in tables:
            writer.write_table(table)
    return (str(path), [t.num_rows for t in tables]), seen


def _unspooled(result: list[pa.Table] | tuple[str, list[int]]) -> list[pa.Table]:
    """The tables of :func:`_label_item`'s result (views of the spooled file, memory-mapped)."""
    if isinstance(result, list):
        return result
    path, rows = result
    merged = pa.ipc.open_file(pa.memory_map(path)).read_all()
    starts = np.cumsum([0, *rows]).tolist()
    return [merged.slice(a, b - a) for a, b in pairwise(starts)]


def _label_tables(item: _LabelItem) -> tuple[list[pa.Table], int]:
    tables, seen = [], 0

    def trajectories():
        if item.block is not None:
            for parent_id, steps in item.block.episodes():
                steps = steps.sort("step")
                yield from episode_trajectories(item.episodes[parent_id], item.block.split, steps)
                for video in item.attached.get(parent_id, ()):
                    yield video.load(item.episodes[parent_id], steps)
        for video in item.lone:
            yield video.load()

    last = None
    for traj in trajectories():
        rows = item.builder.samples(traj)
        if rows:
            tables.append(pa.Table.from_pylist(rows, schema=SAMPLE_SCHEMA))
        if traj.trajectory_id != last:
            last, seen = traj.trajectory_id, seen + 1
    return tables, seen


def _write_samples(
    dataset: Path,
    out: Path,
    config: LabelConfig,
    corpus: MatchedCorpus | None,
    progress: Progress | None,
    engine: Engine | None,
    parents_per_item: int,
) -> LabelReport:
    dataset_manifest = read_manifest(dataset)
    episodes = read_episodes(dataset)
    reference = reference_policies(list(episodes.values()), config.reference_policy)
    ranking, ranking_skipped = _ranking_index(dataset, config.ranking_confidence)
    infos = [
        TrajectoryInfo(
            ep["parent_id"],
            ep["parent_id"],
            ep["split"],
            ep["source"],
            ep["task"],
            tuple(ep["camera_views"]),
            {1: "successful", 0: "failure"}.get(ep["outcome"]),
        )
        for ep in episodes.values()
    ]
    videos = corpus.videos if corpus is not None else []
    plan = plan_pairs(infos + [v.info for v in videos], config)
    builder = SampleBuilder(config, AuditMasks.load(dataset), reference, ranking, plan)

    files_out = OutputFiles.start(out)
    written: list[ShardInfo] = []
    counts: dict[str, int] = {}
    total, done = len(infos) + len(videos), 0
    attached: dict[str, list] = defaultdict(list)  # parent id -> its matched videos
    unattached: dict[str, list] = defaultdict(list)  # split -> videos without a parent
    for video in videos:
        if video.matched_parent is not None:
            attached[video.matched_parent].append(video)
        else:
            unattached[video.info.split].append(video)

    spool = None
    if isinstance(engine, LocalEngine):  # its workers share this disk: tables come as files
        spool = out / ".work" / "spool"
        shutil.rmtree(spool, ignore_errors=True)
        spool.mkdir(parents=True)
    spool_name = None if spool is None else str(spool)

    def items(split: str):
        for block in step_blocks(dataset, split, parents_per_item):
            mine = {p: attached[p] for p in block.parents if p in attached}
            videos = [v.info.trajectory_id for found in mine.values() for v in found]
            yield _LabelItem(
                builder.for_item(list(block.parents), [*block.parents, *videos]),
                block,
                {p: episodes[p] for p in block.parents},
                mine,
                spool=spool_name,
            )
        lone = unattached[split]
        for start in range(0, len(lone), parents_per_item):
            part = lone[start : start + parents_per_item]
            ids = [v.info.trajectory_id for v in part]
            yield _LabelItem(builder.for_item([], ids), None, {}, {}, tuple(part), spool_name)

    for split in SPLITS:
        writer = ShardWriter(
            out, split, SAMPLE_SCHEMA, stem="samples", table="sample", on_create=files_out.create
        )
        count = 0
        for result, trajectories in map_ordered(engine, _label_item, items(split), window=16):
            for table in _unspooled(result):
                writer.write(table)
                count += table.num_rows
            done += trajectories
            if progress:
                progress("label", done, total)
        shards = writer.close()  # the last views of spooled files are written
        if spool is not None:
            for spooled in spool.iterdir():
                spooled.unlink()
        if count:
            counts[split] = count
            written += shards
    if corpus is not None:
        write_table_atomic(files_out.create(out / MATCHES), match_table(corpus.records))
        written.append(table_info(out, out / MATCHES, "parent_matches", "all", len(corpus.records)))
    pairs = pa.Table.from_pylist(
        sorted(plan.pairs, key=lambda p: p["pair_id"]), schema=PREFERENCE_SCHEMA
    )
    write_table_atomic(files_out.create(out / "preferences.parquet"), pairs)
    written.append(
        table_info(out, out / "preferences.parquet", "preferences", "all", pairs.num_rows)
    )
    if spool is not None:
        shutil.rmtree(spool)
    files_out.remove_stale()
    by_kind: dict[str, int] = defaultdict(int)
    for p in plan.pairs:
        by_kind[p["pair_kind"]] += 1
    report = LabelReport(
        str(out),
        counts,
        pairs.num_rows,
        dict(by_kind),
        dict(plan.skipped),
        ranking_skipped,
        {k: list(v) for k, v in sorted(reference.items())},
    )
    atomic_write_json(
        out / MANIFEST,
        {
            "fierce_version": __version__,
            "schema_version": SAMPLE_SCHEMA_VERSION,
            "table": "samples",
            "dataset": str(dataset),
            "dataset_run_key": dataset_manifest.get("run_key"),
            "config": config.to_json(),
            "reference_policy": report.reference_policy,
            "counts": {"samples": counts, "preference_pairs": pairs.num_rows, **by_kind},
            "corpus": corpus.summary() if corpus is not None else None,
            "files": [s.__dict__ for s in written],
        },
    )
    files_out.finish()
    mark_verified(out)
    return report


def mask_table(samples: Path) -> pl.DataFrame:
    """Per source, split and sample kind: samples, the rate of each mask, and the reasons
    counted (``fierce masks``)."""
    frame = pl.scan_parquet(samples / "*" / "samples-*.parquet").select(
        "source",
        "split",
        "sample_kind",
        *[f"mask_{loss}" for loss in LOSSES],
        *[f"reason_{loss}" for loss in LOSSES],
    )
    rates = (
        frame.group_by("source", "split", "sample_kind")
        .agg(
            pl.len().alias("samples"),
            *[pl.col(f"mask_{loss}").cast(pl.Float64).mean().alias(loss) for loss in LOSSES],
        )
        .sort("source", "split", "sample_kind")
        .collect()
    )
    return rates


def reason_counts(samples: Path) -> pl.DataFrame:
    """(source, split, loss, reason, samples) for every masked loss; a sample masked for
    several reasons counts once under each."""
    frame = pl.scan_parquet(samples / "*" / "samples-*.parquet")
    parts = [
        frame.filter(pl.col(f"mask_{loss}") == 0)
        .select("source", "split", pl.col(f"reason_{loss}").str.split(REASON_SEPARATOR))
        .explode(f"reason_{loss}")
        .group_by("source", "split", pl.col(f"reason_{loss}").alias("reason"))
        .agg(pl.len().alias("samples"))
        .with_columns(pl.lit(loss).alias("loss"))
        .select("source", "split", "loss", "reason", "samples")
        for loss in LOSSES
    ]
    return pl.concat(parts).sort("source", "split", "loss", "reason").collect()


class NotASampleDirectoryError(FierceError, FileNotFoundError):
    """A directory that holds no finished sample directory of the label stage."""


def read_sample_manifest(samples: Path) -> dict:
    """The manifest of the sample directory ``samples``, once its files are verified against
    it (VerifyError naming each file that does not match)."""
    path = samples / MANIFEST
    if not path.is_file():
        raise NotASampleDirectoryError(f"{samples}: no {MANIFEST}; not a sample directory")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise NotASampleDirectoryError(f"{path}: unreadable: {err}") from None
    if not isinstance(data, dict) or data.get("table") != "samples":
        what = "a dataset's" if isinstance(data, dict) and data.get("format") else "not a sample"
        raise NotASampleDirectoryError(f"{samples}: {MANIFEST} is {what} manifest")
    ensure_verified(samples)
    return data
