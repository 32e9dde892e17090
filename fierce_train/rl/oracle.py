"""The oracle dense reward: the simulator's own shaped reward in place of the evaluator's terms,
a benchmark condition whose answer is known (what a learned reward is measured against)::

    r_t = eta * d_t * (2 y - 1) + c * sum_{i=0}^{l-1} gamma^i * r_sim[s_t + i]
          + c * d_t * y * R_success * gamma^l / (1 - gamma)

for a decision transition of a reward table (:mod:`.relabel`): d_t, y and the realized chunk
length l are the table's, gamma is per command, c the oracle's coefficient, r_sim[s] MetaWorld's
reward after the command of control step s (the outcome sidecar's ``sim_reward``, written by
:func:`fierce_data.sim.peg_insert_log.write_rollout`) and s_t the decision's control step,
``(timestamp_ns - EPOCH_NS) / CONTROL_DT_NS``: a decision is stamped with its chunk's header
stamp, :func:`~fierce_data.sim.peg_insert_log.step_stamp` of the step it was planned at.

**Success is absorbing at the reward's maximum** (the last term). MetaWorld's reward is meant
for episodes that run to the time limit: a solved task goes on earning R_success = 10 (its
value at success, measured) every step. Here a success ends the episode (d = 1), so without
that term a policy would earn more by carrying the peg beside the hole than by inserting it (a
dropped peg carried for 400 steps summed 802, successes 130-274 on the same corpus); the term
is what the steps after the success would have earned, discounted, and a failure earns nothing
after it.

A row's log is named by its ``parent_id`` (restore writes ``{source}:{log}:{sha256[:12]}:
{episode}``): :func:`log_key` keeps ``{log}:{sha256[:12]}``, so the ``rollout-000`` of two
rounds stay apart, and :func:`recorded_sidecars` keys the sidecars a restored dataset's
manifest names the same way. The terms are stored as ``outcome_term``, ``oracle_term`` and
``success_term``; the evaluator's terms stay in the table as relabel wrote them but are not
in the sum. Excluded transitions keep a null reward. A corpus recorded without
``sim_reward`` cannot be given this reward (:class:`OracleRewardError`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl
import yaml

from fierce_data.dataset.verify import read_manifest
from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file
from fierce_data.ingest.ros_streams import log_name
from fierce_data.label.manifest import read_sample_manifest
from fierce_data.sim.peg_insert import CONTROL_DT_NS
from fierce_data.sim.peg_insert_log import EPOCH_NS

SUCCESS_REWARD = 10.0  # MetaWorld v3's reward at a solved step (R_success)

# log key (log_key) -> its outcome sidecar, as a mapping or a function (None: no sidecar)
Sidecars = Mapping[str, Path] | Callable[[str], Path | None]


class OracleRewardError(FierceError, ValueError):
    """A transition whose simulator reward is not known: no sidecar for its log, or a sidecar
    without ``sim_reward`` for its steps."""


def log_key(parent_id: str, source: str) -> str:
    """``{log}:{sha256[:12]}`` of a restored parent id (the log's name and content)."""
    return parent_id.removeprefix(f"{source}:").rsplit(":", 1)[0]


def recorded_sidecars(*datasets: Path) -> dict[str, Path]:
    """The outcome sidecar of every log the restored ``datasets`` were made from, by
    :func:`log_key`, as their manifests recorded them (each sidecar checked against the
    sha256 restore recorded: the reward is read from the file the outcome came from)."""
    found = {}
    for dataset in datasets:
        for source in read_manifest(Path(dataset))["sources"]:
            for sidecar in source["sidecars"]:
                path = Path(sidecar["path"])
                if not path.is_file() or sha256_file(path) != sidecar["sha256"]:
                    raise OracleRewardError(
                        f"{path}: not the outcome sidecar {dataset} was restored from "
                        "(gone or changed since)"
                    )
                key = f"{log_name(Path(source['log']))}:{source['sha256'][:12]}"
                found[key] = path
    return found


def sim_rewards(path: Path) -> np.ndarray:
    """The ``sim_reward`` of an outcome sidecar: r_sim per control step from step 0."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise OracleRewardError(f"{path}: unreadable sidecar: {err}") from None
    values = data.get("sim_reward") if isinstance(data, dict) else None
    if values is None:
        raise OracleRewardError(f"{path}: sim_reward: missing (recorded without it)")
    try:
        rewards = np.asarray(values, float)
    except (TypeError, ValueError):
        rewards = np.array([np.nan])
    if rewards.ndim != 1 or not np.isfinite(rewards).all():
        raise OracleRewardError(f"{path}: sim_reward: not a list of finite numbers")
    return rewards


def oracle_rewards(
    table: pl.DataFrame, sidecars: Sidecars, coefficient: float, eta: float, gamma: float
) -> pl.DataFrame:
    """``table`` (a reward table's rows) with ``outcome_term``, ``oracle_term`` (the chunk's
    discounted steps), ``success_term`` (the absorbing success) and, on the bootstrap-valid
    rows, ``reward``, their sum (the module's equation); ``gamma`` below 1."""
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must lie in (0, 1) for the absorbing success, got {gamma}")
    lookup = sidecars.get if isinstance(sidecars, Mapping) else sidecars
    loaded: dict[Path, np.ndarray] = {}
    oracle = []
    columns = ("transition_id", "parent_id", "source", "timestamp_ns", "chunk_length")
    columns += ("done", "outcome")
    rows = table.select(columns).iter_rows()
    absorbing = []
    for transition, parent, source, stamp, length, done, outcome in rows:
        path = lookup(log_key(parent, source))
        if path is None:
            raise OracleRewardError(f"{parent}: no outcome sidecar for the log of {transition}")
        if path not in loaded:
            loaded[path] = sim_rewards(path)
        recorded = loaded[path]
        step, off_step = divmod(stamp - EPOCH_NS, CONTROL_DT_NS)
        if off_step or not 0 <= step <= len(recorded) - length:
            raise OracleRewardError(
                f"{path}: sim_reward: {len(recorded)} control steps, transition "
                f"{transition} needs {length} from the stamp {stamp}"
            )
        steps = recorded[step : step + length]
        oracle.append(coefficient * float(np.sum(gamma ** np.arange(length) * steps)))
        # the solved state goes on earning R_success
        solved = SUCCESS_REWARD * gamma**length / (1.0 - gamma) if done and outcome == 1 else 0
        absorbing.append(coefficient * solved)
    outcome = pl.when("done").then(eta * (2.0 * pl.col("outcome") - 1)).otherwise(0.0)
    terms = table.with_columns(
        outcome_term=outcome,
        oracle_term=pl.Series(oracle, dtype=float),
        success_term=pl.Series(absorbing, dtype=float),
    )
    total = pl.col("outcome_term") + pl.col("oracle_term") + pl.col("success_term")
    return terms.with_columns(reward=pl.when("bootstrap_valid").then(total)).cast(
        {name: pl.Float32 for name in ("outcome_term", "oracle_term", "success_term", "reward")}
    )


def run_oracle_rewards(
    table: pl.DataFrame,
    demo_samples: Path,
    datasets: Sequence[Path],
    coefficient: float,
    eta: float,
    gamma: float,
) -> pl.DataFrame:
    """:func:`oracle_rewards` of a refinement run's replay: the sidecars of the dataset the
    demonstrations' samples were labelled from and of every round's restored ``datasets``."""
    demos = Path(read_sample_manifest(demo_samples)["dataset"])
    sidecars = recorded_sidecars(demos, *datasets)
    return oracle_rewards(table, sidecars, coefficient, eta, gamma)
