"""Label rules: progress targets, failure queries, and which losses a sample may supervise.

The evaluator has five losses (paper, eq. general_loss): progress, preference, dynamics,
failure, ranking. Every sample carries ``mask_<loss>`` (1 = may supervise) and, when 0,
``reason_<loss>``: every code of ``REASONS`` that masked it, ``code;code``. The rules are
those of docs/design.md:

* unknown action semantics (a severe audit finding on the command, e.g. measured
  displacement), a passive recording (no command logged) or an unmatched parent mask
  dynamics, failure and ranking; a matched corpus video leaves failure and ranking to its
  parent's own views (one execution, counted once);
* rewound / reversed / instruction-mismatched videos derived from a trajectory supervise
  preference only;
* a corpus video matched with a mark (:data:`DOUBTS`) keeps its parent and split but not
  what the mark makes wrong: a video labelled with another task's instruction supervises no
  progress or preference (its corpus label is about another instruction), a mirrored one no
  action loss (its frames are not what the parent's commands did), and a rewound one (it
  plays its parent backward somewhere) nothing at windows whose frames do not run forward,
  and no whole-trajectory progress or preference; its forward windows take their progress
  from the parent step each frame shows;
* unknown or unverified outcomes, interventions and external stops (time-limit truncation)
  are never failure labels;
* dynamics needs a fully executed prefix (``chunk_length == H``) and a valid frame at t+H;
  a recording without a camera has no frames at all, so every sample of it masks dynamics
  (its target is the embedding of the frame at t+H), while the other losses keep what the
  other rules give them: their targets (progress, outcome, branch order) need no frame, and
  the window still holds the proprio states and the commands before t;
* failure labels need the episode's policy and collection round to be the reference
  policy of its source (by default the latest round recorded for that source);
* severe audit findings mask what they affect: on a camera, every loss of that view; on the
  state, every loss; on the command or gripper command, the action-dependent losses.

Progress targets follow Robometer's first-frame-relative definition: frame i of a successful
trajectory of N frames has progress i / (N - 1), or i / (c N - 1) capped at 1 with a
per-source success cutoff c (the task is done after the first c N frames). A trajectory whose
``partial_success`` p < 1 has one known value, p at its last frame; its other frames are
masked (Robometer writes 0 there, which claims no progress; masking claims nothing).
Trajectories that did not succeed have no progress target.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

LOSSES = ("progress", "preference", "dynamics", "failure", "ranking")
ACTION_LOSSES = ("dynamics", "failure", "ranking")

REASONS = {
    "invalid_step": "the anchor step is invalid (stale or missing stream)",
    "not_successful": "progress is defined only on successful trajectories",
    "partial_success_not_final": "partial success labels only the last frame",
    "derived_preference_only": "a rewound, reversed or instruction-mismatched video",
    "no_preference_pair": "no preference pair uses this sample",
    "not_a_decision": "a whole-trajectory sample (preference unit), not a decision window",
    "action_semantics_unknown": "a severe audit finding on the command",
    "observation_corrupt": "a severe audit finding on a camera or the state",
    "parent_unmatched": "action-free video without an accepted parent match",
    "no_chunk_at_t": "no command chunk known at t",
    "no_command_logged": "a passive recording: the source logged no command",
    "prefix_not_fully_executed": "realized chunk length below H",
    "no_future_frame": "no valid frame at t+H",
    "no_camera_logged": "a recording without a camera: its samples have no frames, so no "
    "frame at t+H",
    "outcome_unknown": "no outcome recorded",
    "outcome_unverified": "outcome reported but not independently verified",
    "intervention": "an operator intervened: not a policy failure",
    "external_stop": "time-limit truncation or external stop: not a task termination",
    "policy_round_mismatch": "episode policy / round differ from the source's reference policy",
    "no_policy_recorded": "no policy_id / collection round recorded",
    "no_same_state_branches": "no clearly ordered same-state branch pair at this step",
    "counted_on_parent": "a matched corpus video: the parent's own views carry its outcome",
    "video_rewound": "a matched corpus video that plays its parent backward here, or whose "
    "corpus label describes a rewound whole",
    "instruction_mismatch": "a matched corpus video labelled with another task's instruction",
    "video_mirrored": "a matched corpus video flipped left-right: the parent's commands are not "
    "its actions",
}

# what a mark of a matched corpus video (:attr:`Trajectory.doubts`) masks on every sample;
# a rewound video's forward windows keep their labels (samples.py)
DOUBTS = {
    "video_rewound": ("progress", "preference"),  # trajectory samples; windows: see samples
    "instruction_mismatch": ("progress", "preference"),
    "video_mirrored": ACTION_LOSSES,
}


@dataclass(frozen=True)
class LabelConfig:
    """What the label stage is told (recorded in the sample manifest)."""

    window: int = 3  # observation frames per sample, the anchor last
    window_stride: int = 2  # steps between window frames
    anchor_stride: int = 1  # decisions (or frames of action-free videos) between anchors
    success_cutoff: dict[str, float] = field(default_factory=dict)  # source -> c in (0, 1]
    preference_margin: float = 0.2  # partial-success pairs need at least this difference
    ranking_confidence: float = 0.9  # Wilson bound level for ranking pairs
    reference_policy: dict[str, tuple[str, int]] = field(default_factory=dict)
    seed: int = 0

    def to_json(self) -> dict:
        return {
            **self.__dict__,
            "reference_policy": {k: list(v) for k, v in self.reference_policy.items()},
        }


def progress_targets(
    num_frames: int,
    indices: np.ndarray,
    success_cutoff: float | None = None,
    partial_success: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(targets, known) for frames ``indices`` of a successful trajectory of ``num_frames``
    frames, by the rules in the module docstring."""
    indices = np.asarray(indices, dtype=np.float64)
    if partial_success is not None and abs(partial_success - 1.0) > 1e-6:
        known = indices == num_frames - 1
        return np.where(known, partial_success, np.nan).astype(np.float32), known
    if success_cutoff is not None and 0 < success_cutoff < 1:
        denominator = max(1.0, int(success_cutoff * num_frames) - 1)
    else:
        denominator = max(1.0, num_frames - 1)
    targets = np.minimum(1.0, indices / denominator).astype(np.float32)
    return targets, np.ones(len(indices), dtype=bool)


def failure_reason(episode: dict, reference: dict[str, tuple[str, int]]) -> str | None:
    """Why an episode's outcome cannot be a failure label for its source's reference policy
    (None: it can)."""
    if episode.get("outcome") is None:
        termination = episode.get("termination")
        if termination == "intervention":
            return "intervention"
        if termination == "truncation":
            return "external_stop"
        if episode.get("outcome_reported") is not None:
            return "outcome_unverified"
        return "outcome_unknown"
    policy, round_ = episode.get("policy_id"), episode.get("collection_round")
    if policy is None or round_ is None:
        return "no_policy_recorded"
    expected = reference.get(episode["source"])
    if expected is None or (policy, round_) != tuple(expected):
        return "policy_round_mismatch"
    return None


def reference_policies(episodes: list[dict], declared: dict[str, tuple[str, int]]) -> dict:
    """The reference (policy_id, round) per source: declared, or the latest recorded round
    and its most common policy."""
    counts: dict[str, dict[tuple[str, int], int]] = defaultdict(lambda: defaultdict(int))
    for ep in episodes:
        if ep.get("policy_id") is not None and ep.get("collection_round") is not None:
            counts[ep["source"]][(ep["policy_id"], ep["collection_round"])] += 1
    chosen = {}
    for source, by_policy in counts.items():
        latest = max(r for _, r in by_policy)
        chosen[source] = max(
            (k for k in by_policy if k[1] == latest), key=lambda k: (by_policy[k], k[0])
        )
    return {**chosen, **{k: tuple(v) for k, v in declared.items()}}


@dataclass
class AuditMasks:
    """Severe audit findings by (source, parent): which losses they take away and why. A
    finding with a time range (a camera frozen for a while) masks only the samples whose
    time span overlaps it."""

    by_parent: dict[tuple[str, str | None], list[tuple[str, int | None, int | None]]] = field(
        default_factory=dict
    )

    @classmethod
    def load(cls, dataset: Path) -> AuditMasks:
        path = dataset / "audit" / "findings.parquet"
        if not path.exists():
            return cls()
        severe = pl.read_parquet(path).filter(pl.col("severity") == "severe")
        found: dict = defaultdict(list)
        for row in severe.iter_rows(named=True):
            span = (row.get("first_ns"), row.get("last_ns"))  # absent in older audits
            found[(row["source"], row["parent_id"])].append((row["field"], *span))
        return cls(dict(found))

    def masked(
        self,
        source: str,
        parent_id: str | None,
        view: str | None,
        span: tuple[int, int] | None = None,
    ) -> dict[str, list]:
        """loss -> reasons, for the losses a parent's (or its source's) severe findings mask
        in the time ``span`` a sample uses (None: the whole episode)."""
        out: dict[str, list[str]] = defaultdict(list)
        for key in ((source, None), (source, parent_id)):
            for field_name, first, last in self.by_parent.get(key, []):
                if first is not None and span is not None and not first <= span[1]:
                    continue  # the finding's range starts after the sample ends
                if last is not None and span is not None and not span[0] <= last:
                    continue  # or ends before it starts
                if field_name in ("state", "gripper_state") or (
                    field_name.startswith("camera_") and field_name == f"camera_{view}"
                ):
                    losses, reason = LOSSES, "observation_corrupt"
                elif field_name in ("command", "gripper_command"):
                    losses, reason = ACTION_LOSSES, "action_semantics_unknown"
                else:
                    continue
                for loss in losses:
                    if reason not in out[loss]:
                        out[loss].append(reason)
        return dict(out)


def command_logged(episode: dict | None) -> bool:
    """False for a passive recording (its episode row has no command convention); True
    without a parent episode (an action-free video), whose own rules apply."""
    return episode is None or episode.get("command_convention") is not None


def convention_of(episode: dict) -> dict:
    return json.loads(episode["command_convention"]) if episode.get("command_convention") else {}
