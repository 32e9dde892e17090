"""A whole peg-insert corpus (:func:`generate_corpus`): every rollout of a spec recorded as a
log with its sidecar and branch rows (:func:`record_rollout`, one work item, in worker
processes), then ``branches.parquet`` and ``corpus.yaml``; and the spec of a ``fierce sim
generate`` command line (:func:`cli_spec`) and back (:func:`command_line`).

A generation that stops part way resumes: each finished rollout leaves its result in
``<out>/.generating/`` beside the spec, and a second call with the same spec and directory
records only the rollouts without one (a log left half written is removed first), then writes
the same bytes a single run would have.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from ..dataset.schema import BRANCH_SCHEMA
from ..engine import LocalEngine
from .peg_insert import (
    ENV_NAME,
    FAILURE_MODES,
    CorpusSpec,
    PegInsertSim,
    rollout_name,
    run_rollout,
)
from .peg_insert_branches import run_branches
from .peg_insert_log import write_rollout

# what `fierce sim generate` can set: option -> CorpusSpec field
CLI_OPTIONS = {
    "--rollouts": "rollouts",
    "--seed": "seed",
    "--image-size": "image_size",
    "--grip-strength": "grip_strength",
    "--grip-fade": "grip_fade",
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
            words += [f"{o} {_words(getattr(spec, f))}" for o, f in CLI_OPTIONS.items()]
            if branch is not None:
                words.append(f"--branch-rollouts {branch}")
            return " ".join(words)
    return None


PARTIAL = ".generating"  # finished rollouts' results while a corpus is being recorded


def _words(value) -> str:
    """A spec value as the command line gives it (a range as its two bounds)."""
    return " ".join(map(str, value)) if isinstance(value, tuple) else str(value)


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
    result = {
        "index": index,
        "termination": rollout.termination,
        "failure": rollout.failure,
        "policy_id": rollout.policy.policy_id,
        "branches": run_branches(sim, spec, rollout),
    }
    record = out / PARTIAL / f"{rollout.name}.json"
    record.with_suffix(".part").write_text(json.dumps(result))
    record.with_suffix(".part").rename(record)  # present only once the rollout is whole
    return result


def _finished(out: Path, spec: CorpusSpec) -> dict[int, dict]:
    """The results of the rollouts an earlier call recorded into ``out`` (none for a new
    directory); refuses a directory that is not an unfinished corpus of ``spec``."""
    partial = out / PARTIAL
    if not out.exists():
        partial.mkdir(parents=True)
        (partial / "spec.json").write_text(json.dumps(spec.to_json()))
        return {}
    if not (partial / "spec.json").exists():
        raise FileExistsError(f"{out} exists and is not an unfinished corpus; choose a new one")
    if json.loads((partial / "spec.json").read_text()) != json.loads(json.dumps(spec.to_json())):
        raise FileExistsError(f"{out} holds an unfinished corpus of another spec")
    results = {}
    for index in range(spec.rollouts):
        record = partial / f"{rollout_name(index)}.json"
        if record.exists():
            results[index] = json.loads(record.read_text())
        else:  # not finished: whatever its worker had written goes
            shutil.rmtree(out / rollout_name(index), ignore_errors=True)
            (out / f"{rollout_name(index)}.outcome.yaml").unlink(missing_ok=True)
    return results


def generate_corpus(
    out: Path,
    spec: CorpusSpec,
    progress: Callable[[str, int, int], None] | None = None,
    workers: int = 1,
) -> dict:
    """Write ``spec.rollouts`` rollouts, their sidecars, ``branches.parquet`` and
    ``corpus.yaml`` (the spec and a summary) into ``out``, which must not exist or hold an
    unfinished corpus of the same spec (it is resumed); ``workers`` processes record rollouts
    side by side (the same bytes for any number, and for a resumed run)."""
    finished = _finished(out, spec)
    items = [(out, spec, index) for index in range(spec.rollouts) if index not in finished]
    results: list[dict] = [finished.get(index, {}) for index in range(spec.rollouts)]
    if progress:
        progress("rollouts", len(finished), spec.rollouts)
    engine = LocalEngine(workers).map_unordered(record_rollout, items)
    for done, result in enumerate(engine, len(finished) + 1):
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
    shutil.rmtree(out / PARTIAL)
    return summary
