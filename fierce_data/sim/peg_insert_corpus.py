"""A whole peg-insert corpus (:func:`generate_corpus`): every rollout of a spec recorded as a
log with its sidecar and branch rows (:func:`record_rollout`, one work item, in worker
processes), then ``branches.parquet`` and ``corpus.yaml``; and the spec of a ``fierce sim
generate`` command line (:func:`cli_spec`) and back (:func:`command_line`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from ..dataset.schema import BRANCH_SCHEMA
from ..engine import LocalEngine
from .peg_insert import ENV_NAME, FAILURE_MODES, CorpusSpec, PegInsertSim, run_rollout
from .peg_insert_branches import run_branches
from .peg_insert_log import write_rollout

# what `fierce sim generate` can set: option -> CorpusSpec field
CLI_OPTIONS = {
    "--rollouts": "rollouts",
    "--seed": "seed",
    "--image-size": "image_size",
    "--branch-states": "branch_states",
    "--candidates": "candidates",
    "--repeats": "repeats",
}


def cli_spec(branch_rollouts: int | None = None, **options) -> CorpusSpec:
    """The spec of a command line: CLI_OPTIONS values, and ``--branch-rollouts N`` for the
    first N rollouts (the default set when None)."""
    spec = CorpusSpec(**options)
    if branch_rollouts is not None:
        spec = replace(spec, branch_rollouts=tuple(range(branch_rollouts)))
    return spec


def command_line(spec: CorpusSpec, out: Path) -> str | None:
    """The `fierce sim generate` command that gives a spec's bytes again; None where the spec
    has no command-line form."""
    options = {field: getattr(spec, field) for field in CLI_OPTIONS.values()}
    first = tuple(range(len(spec.branch_rollouts)))
    for branch in (None, len(first)):
        if cli_spec(branch, **options) == spec:
            words = [f"fierce sim generate --out {out}"]
            words += [f"{o} {getattr(spec, f)}" for o, f in CLI_OPTIONS.items()]
            if branch is not None:
                words.append(f"--branch-rollouts {branch}")
            return " ".join(words)
    return None


_SIMULATORS: dict[tuple[int, int], PegInsertSim] = {}  # per process, by (image size, seed)


def record_rollout(item: tuple[Path, CorpusSpec, int]) -> dict:
    """One work item of :func:`generate_corpus`: rollout ``index`` of the spec written into
    ``out`` (log and sidecar), with its branch rows. A rollout depends on (spec, index) alone,
    not on the rollouts a process recorded before it, so any worker may record any of them and
    the bytes are those of a sequential run."""
    out, spec, index = item
    key = (spec.image_size, spec.seed)
    if key not in _SIMULATORS:
        _SIMULATORS[key] = PegInsertSim(*key)
    sim = _SIMULATORS[key]
    stop_rng = np.random.default_rng([spec.seed, index, 3])
    stop_at = int(stop_rng.integers(60, 200)) if index in spec.interventions else None
    states = spec.branch_states if index in spec.branch_rollouts else 0
    rollout = run_rollout(sim, spec, index, stop_at, states)
    write_rollout(out, rollout, spec, verified=index not in spec.unverified)
    return {
        "index": index,
        "termination": rollout.termination,
        "failure": rollout.failure,
        "policy_id": rollout.policy.policy_id,
        "branches": run_branches(sim, spec, rollout),
    }


def generate_corpus(
    out: Path,
    spec: CorpusSpec,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int = 1,
) -> dict:
    """Write ``spec.rollouts`` rollouts, their sidecars, ``branches.parquet`` and
    ``corpus.yaml`` (the spec and a summary) into ``out``, which must not exist; ``workers``
    processes record rollouts side by side (the same bytes for any number)."""
    out.mkdir(parents=True, exist_ok=False)
    items = [(out, spec, index) for index in range(spec.rollouts)]
    results: list[dict] = [{}] * spec.rollouts
    for done, result in enumerate(LocalEngine(workers).map_unordered(record_rollout, items), 1):
        results[result["index"]] = result
        if progress:
            progress("rollouts", done, spec.rollouts)
    outcomes = {"success": 0, "failure": 0, "deadline": 0, "intervention": 0}
    modes = dict.fromkeys(FAILURE_MODES, 0)
    by_policy: dict[str, dict[str, int]] = {}
    rows = []
    for result in results:  # in rollout order
        outcomes[result["termination"]] += 1
        if result["failure"]:
            modes[result["failure"]] += 1
        counts = by_policy.setdefault(result["policy_id"], {})
        counts[result["termination"]] = counts.get(result["termination"], 0) + 1
        rows += result["branches"]
    pq.write_table(pa.Table.from_pylist(rows, schema=BRANCH_SCHEMA), out / "branches.parquet")
    summary = {
        "env": ENV_NAME,
        "spec": spec.to_json(),
        "regenerate": command_line(spec, out),
        "outcomes": outcomes,
        "failure_modes": modes,
        "outcomes_by_policy": by_policy,
        "branch_sets": len({r["branch_set"] for r in rows}),
        "branch_rows": len(rows),
    }
    (out / "corpus.yaml").write_text(yaml.safe_dump(summary, sort_keys=True))
    return summary
