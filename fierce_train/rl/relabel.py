"""Reward relabeling of decision transitions from one frozen evaluator snapshot (paper, eq.
reward; ``fierce rl relabel``)::

    r_t = eta * d_t * (2 y - 1) - rho * l * dt - beta * f_t
          + alpha * [(1 - d_t) * gamma^l * Phi(h_{t+l}) - Phi(h_t)]

A *transition* is one decision of an execution (a window sample of the label stage: the
history h_t, the chunk A_t known at t, its realized length l) and the execution's next decision,
made when that chunk ended (its timestamp equals the chunk's end, to within half a command
period): h_{t+l}. Phi = p_t is the snapshot's observed progress, f_t the calibrated risk of the
chunk A_t (the causal risk head run over the execution's decisions in order, as it was
trained), l * dt the chunk's realized duration in seconds and gamma^l the per-transition
discount with gamma per command.

**Termination.** d_t = 1 on the transition whose chunk ends the execution by a task termination
(success, the declared deadline, a predefined failure); the potential of a terminal state is 0.
A time-limit truncation is not a termination (d_t = 0).

**Excluded transitions** (``bootstrap_valid`` false, ``reward`` null, the reason in
``excluded``) are left out of the Bellman update, never given a reward of 0:

* ``unknown_outcome`` - the terminal transition of an execution whose outcome nobody verified
  (its outcome term is unknown);
* ``intervention`` - the transition an operator's stop ended: what came after was not the
  policy's continuation;
* ``truncated`` - the last transition of a truncated (or unknown) ending: no valid pre-reset
  context to bootstrap from;
* ``no_next_decision`` - a transition whose next decision is missing from the log.

Every term is stored beside the sum (where it is defined), with gamma^l, d_t, the snapshot id
and the coefficients in the manifest; the observation at t and at t + l (the frame's JPEG and
the proprio state) and the chunk travel with each row, so the table is a replay buffer on its
own. Output layout, like every stage's::

    manifest.json               written last: snapshot, coefficients, sample manifests, counts
    <split>/rewards-NNNNN.parquet

Rerunning with the same snapshot and samples writes the same bytes.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from fierce_data import __version__
from fierce_data.dataset.output import OutputFiles, check_target, exclusive
from fierce_data.dataset.schema import SPLITS
from fierce_data.dataset.shards import MANIFEST, ShardWriter, atomic_write_json
from fierce_data.dataset.verify import mark_verified
from fierce_data.hashing import sha256_file
from fierce_data.label.manifest import read_sample_manifest

from ..data.directory import sample_files
from ..evaluator.scoring import executions, scored_executions
from ..evaluator.snapshot import Snapshot
from .config import RewardConfig

Progress = Callable[[str, int, int], None]
TERMINAL = ("success", "deadline", "failure")  # task terminations: d_t = 1
EXCLUSIONS = ("unknown_outcome", "intervention", "truncated", "no_next_decision")
REWARD_TERMS = ("outcome_term", "time_term", "risk_term", "potential_term")
REWARD_SCHEMA_VERSION = "rewards.1"


_chunk = pa.list_(pa.list_(pa.float32()))
REWARD_SCHEMA = pa.schema(
    [
        pa.field("transition_id", pa.string(), False),  # the decision's sample id
        pa.field("trajectory_id", pa.string(), False),
        pa.field("parent_id", pa.string(), False),
        pa.field("view", pa.string(), False),
        pa.field("split", pa.string(), False),
        pa.field("source", pa.string(), False),
        pa.field("task", pa.string()),
        pa.field("policy_id", pa.string()),
        pa.field("collection_round", pa.int32()),
        pa.field("anchor_step", pa.int32()),
        pa.field("timestamp_ns", pa.int64(), False),
        pa.field("next_timestamp_ns", pa.int64()),  # the next decision's (null: none)
        pa.field("chunk", _chunk, False),
        pa.field("chunk_length", pa.int16(), False),  # l
        pa.field("duration_s", pa.float32(), False),  # l * dt
        pa.field("remaining_steps", pa.int32()),
        pa.field("frame", pa.binary()),  # the observation at t: its frame's JPEG ...
        pa.field("state", pa.list_(pa.float32())),  # ... and proprio state
        pa.field("next_frame", pa.binary()),  # at t + l (null: terminal or excluded)
        pa.field("next_state", pa.list_(pa.float32())),
        pa.field("outcome", pa.int8()),
        pa.field("termination", pa.string()),
        pa.field("done", pa.bool_(), False),  # d_t
        pa.field("discount", pa.float32(), False),  # gamma^l
        pa.field("progress", pa.float32(), False),  # Phi(h_t)
        pa.field("next_progress", pa.float32()),  # Phi(h_{t+l}) (null: terminal or none)
        pa.field("risk", pa.float32(), False),  # calibrated f_t
        pa.field("risk_logit", pa.float32(), False),
        *[pa.field(term, pa.float32()) for term in REWARD_TERMS],
        pa.field("reward", pa.float32()),  # null where excluded
        pa.field("bootstrap_valid", pa.bool_(), False),
        pa.field("excluded", pa.string()),  # the reason (EXCLUSIONS), null when valid
    ],
    metadata={"fierce.table": "rewards", "fierce.schema_version": REWARD_SCHEMA_VERSION},
)
_RAW_COLUMNS = (
    "sample_id",
    "sample_kind",
    "trajectory_id",
    "parent_id",
    "view",
    "split",
    "source",
    "task",
    "policy_id",
    "collection_round",
    "anchor_step",
    "timestamp_ns",
    "chunk",
    "chunk_length",
    "chunk_end_ns",
    "episode_end_ns",
    "remaining_steps",
    "frames",
    "window_states",
    "outcome",
    "termination",
)


@dataclass(frozen=True)
class RelabelReport:
    out: str
    snapshot_id: str
    transitions: dict[str, int]  # per split
    valid: int
    excluded: dict[str, int]  # per reason
    skipped: int  # window samples without a command chunk (no decision)


def rewards(
    progress: np.ndarray,
    next_progress: np.ndarray,
    risk: np.ndarray,
    duration_s: np.ndarray,
    chunk_length: np.ndarray,
    done: np.ndarray,
    outcome: np.ndarray,
    config: RewardConfig,
) -> dict[str, np.ndarray]:
    """The terms of eq. reward and their sum, per transition (float64). ``outcome`` is y
    (NaN unknown), ``next_progress`` Phi(h_{t+l}) (NaN unknown); a term that needs an unknown
    value is NaN, and so is the sum."""
    done = done.astype(bool)
    discount = config.gamma ** chunk_length.astype(np.float64)
    outcome_term = np.where(done, config.eta * (2 * outcome - 1), 0.0)
    future = np.where(done, 0.0, discount * next_progress)  # a terminal state's potential is 0
    terms = {
        "outcome_term": outcome_term,
        "time_term": -config.rho * duration_s,
        "risk_term": -config.beta * risk,
        "potential_term": config.alpha * (future - progress),
    }
    terms["reward"] = sum(terms[name] for name in REWARD_TERMS)
    terms["discount"] = discount
    return terms


@torch.no_grad()
def _decision_scores(snapshot: Snapshot, samples: Path, split: str) -> dict[str, tuple]:
    """sample id -> (Phi(h_t), risk logit) of every decision window of a split."""
    scores = {}
    for run, _, z, logits, _ in scored_executions(snapshot.model, samples, split):
        progress = snapshot.model.progress(z).cpu().numpy()
        for sample, p, logit in zip(run, progress, logits.cpu().numpy(), strict=True):
            scores[sample["sample_id"]] = (float(p), float(logit))
    return scores


def _windows(samples: Path, split: str) -> Iterator[pa.Table]:
    """The window samples of a split, one row group at a time, in file order."""
    for path in sample_files(samples, split):
        file = pq.ParquetFile(path)
        for group in range(file.num_row_groups):
            table = file.read_row_group(group, columns=list(_RAW_COLUMNS))
            yield table.filter(pc.equal(table["sample_kind"], "window"))


def _executions(samples: Path, split: str) -> Iterator[list[dict]]:
    """The raw window rows of each execution, in the label stage's anchor order."""
    return executions(row for table in _windows(samples, split) for row in table.to_pylist())


def _values(rows: list[dict], key: str) -> np.ndarray:
    """A column of rows as float64, NaN where None."""
    return np.array([np.nan if r[key] is None else r[key] for r in rows], float)


def _last(values):
    return values[-1] if values else None


def transitions(run: list[dict], scores: dict[str, tuple], calibrate, config: RewardConfig):
    """The reward rows of one execution's decisions (those with a command chunk)."""
    decisions = [row for row in run if row["chunk"] and row["chunk_length"]]
    rows = []
    for i, row in enumerate(decisions):
        length = int(row["chunk_length"])
        start, end = row["timestamp_ns"], row["chunk_end_ns"]
        tolerance = (end - start) / length / 2
        following = decisions[i + 1] if i + 1 < len(decisions) else None
        if following is not None and abs(following["timestamp_ns"] - end) > tolerance:
            following = None  # the next decision in the log is not the one made at t + l
        ends_episode = following is None and abs(row["episode_end_ns"] - end) <= tolerance
        termination = row["termination"]
        done = ends_episode and termination in TERMINAL
        excluded = None
        if done and row["outcome"] is None:
            excluded = "unknown_outcome"
        elif ends_episode and termination == "intervention":
            excluded = "intervention"
        elif ends_episode and not done:
            excluded = "truncated"
        elif not done and following is None:
            excluded = "no_next_decision"
        progress, logit = scores[row["sample_id"]]
        nxt = None if done or excluded else following
        rows.append(
            {
                "transition_id": row["sample_id"],
                **{k: row[k] for k in ("trajectory_id", "parent_id", "view", "split", "source")},
                **{k: row[k] for k in ("task", "policy_id", "collection_round", "anchor_step")},
                "timestamp_ns": start,
                "next_timestamp_ns": None if following is None else following["timestamp_ns"],
                "chunk": row["chunk"],
                "chunk_length": length,
                "duration_s": (end - start) / 1e9,
                "remaining_steps": row["remaining_steps"],
                "frame": _last(row["frames"]),
                "state": _last(row["window_states"] or []),
                "next_frame": None if nxt is None else _last(nxt["frames"]),
                "next_state": None if nxt is None else _last(nxt["window_states"] or []),
                "outcome": row["outcome"],
                "termination": termination,
                "done": done,
                "progress": progress,
                "next_progress": None if nxt is None else scores[nxt["sample_id"]][0],
                "risk_logit": logit,
                "bootstrap_valid": excluded is None,
                "excluded": excluded,
            }
        )
    if not rows:
        return rows, len(run)
    risk = np.asarray(calibrate(_values(rows, "risk_logit")), float)
    terms = rewards(
        _values(rows, "progress"),
        _values(rows, "next_progress"),
        risk,
        _values(rows, "duration_s"),
        _values(rows, "chunk_length"),
        _values(rows, "done") > 0,
        _values(rows, "outcome"),
        config,
    )
    for j, row in enumerate(rows):
        row["risk"] = float(risk[j])
        row["discount"] = float(terms["discount"][j])
        for name in (*REWARD_TERMS, "reward"):
            value = terms[name][j]
            row[name] = None if np.isnan(value) else float(value)
        if row["excluded"] is not None:
            row["reward"] = None
    return rows, len(run) - len(decisions)


def relabel(
    snapshot: Snapshot,
    samples: Sequence[Path],
    out: Path,
    config: RewardConfig = RewardConfig(),
    progress: Progress | None = None,
) -> RelabelReport:
    """Write the reward table of every decision transition of the sample directories (a replay
    of several rounds is several directories) scored by one frozen ``snapshot``."""
    check_target(out, "rewards")
    with exclusive(out):
        return _relabel(snapshot, [Path(s) for s in samples], out, config, progress)


def _relabel(snapshot, samples, out, config, progress) -> RelabelReport:
    splits = {
        directory: [s for s in SPLITS if s in read_sample_manifest(directory)["counts"]["samples"]]
        for directory in samples
    }
    files_out = OutputFiles.start(out)
    written, counts, excluded = [], Counter(), Counter()
    skipped = valid = 0
    total, done = sum(len(v) for v in splits.values()), 0
    for split in SPLITS:
        writer = ShardWriter(
            out, split, REWARD_SCHEMA, stem="rewards", table="rewards", on_create=files_out.create
        )
        for directory in samples:
            if split not in splits[directory]:
                continue
            scores = _decision_scores(snapshot, directory, split)
            for run in _executions(directory, split):
                rows, without_chunk = transitions(run, scores, snapshot.calibrator.apply, config)
                skipped += without_chunk
                if rows:
                    writer.write(pa.Table.from_pylist(rows, schema=REWARD_SCHEMA))
                    counts[split] += len(rows)
                    valid += sum(r["bootstrap_valid"] for r in rows)
                    excluded.update(r["excluded"] for r in rows if r["excluded"])
            done += 1
            if progress:
                progress("relabel", done, total)
        written += writer.close()
    files_out.remove_stale()
    report = RelabelReport(
        str(out), snapshot.id, dict(counts), valid, dict(sorted(excluded.items())), skipped
    )
    atomic_write_json(
        out / MANIFEST,
        {
            "fierce_version": __version__,
            "schema_version": REWARD_SCHEMA_VERSION,
            "table": "rewards",
            "snapshot_id": snapshot.id,
            "snapshot_stage": snapshot.card.get("stage"),
            "coefficients": config.to_dict(),
            "samples": [
                {"path": str(d), "manifest_sha256": sha256_file(d / MANIFEST)} for d in samples
            ],
            "counts": {
                "transitions": report.transitions,
                "bootstrap_valid": valid,
                "excluded": report.excluded,
                "windows_without_chunk": skipped,
            },
            "files": [s.__dict__ for s in written],
        },
    )
    files_out.finish()
    mark_verified(out)
    return report
