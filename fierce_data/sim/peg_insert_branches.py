"""Same-state branches of a peg-insert rollout, for ranking supervision (:func:`run_branches`).

**Branches**: the simulator is saved at decisions of a rollout once the peg is lifted; from
each saved state, K candidate chunks are drawn from the corpus's policies in turn (their own
noise and lapses), each executed and then continued by the reference policy (the latest
round's, the failure reference of the labels) with the same remaining time and terminations,
M times with fresh noise; the success fraction ȳ per candidate is recorded with the branch
relation.
"""

from __future__ import annotations

import copy

import numpy as np

from .peg_insert import (
    MAX_STEPS,
    CorpusSpec,
    FailureMonitor,
    PegInsertSim,
    PolicySpec,
    Rollout,
    policy_chunk,
    reference_policy,
)
from .peg_insert_log import step_stamp


def _continue(
    sim: PegInsertSim,
    policy: PolicySpec,
    speed: float,
    horizon: int,
    rng: np.random.Generator,
    first_chunk: np.ndarray,
    monitor: FailureMonitor,
) -> bool:
    """Execute a chunk open-loop, then the reference policy's chunks, until success, a
    predefined failure or T_max: the same terminations as a rollout."""
    chunk = first_chunk
    while True:
        for action in chunk:
            if sim.step(action):
                return True
            if monitor.check(sim.obs) or sim.steps >= MAX_STEPS:
                return False
        chunk = policy_chunk(sim, policy, speed, horizon, rng)


def run_branches(sim: PegInsertSim, spec: CorpusSpec, rollout: Rollout) -> list[dict]:
    """At each saved state of a rollout, K candidate chunks drawn from the policies in turn
    (each with its own noise and lapses), each executed and then continued by the reference
    policy with the same remaining time, M times with fresh noise (the same worn gripper, from
    its state at the saved decision)."""
    reference = reference_policy(spec)
    sim.gripper = rollout.gripper
    rows = []
    for step, state, monitor in rollout.branch_points:
        name = f"{rollout.name}@step{step}"
        for k in range(spec.candidates):
            policy = spec.policies[k % len(spec.policies)]
            sim.restore(state)
            draw = np.random.default_rng([spec.seed, rollout.task_index, step, k])
            chunk = policy_chunk(sim, policy, rollout.speed, spec.horizon, draw)
            successes = 0
            for repeat in range(spec.repeats):
                sim.restore(state)
                successes += _continue(
                    sim,
                    reference,
                    rollout.speed,
                    spec.horizon,
                    np.random.default_rng([spec.seed, rollout.task_index, step, k, repeat]),
                    chunk,
                    copy.deepcopy(monitor),
                )
            rows.append(
                {
                    "branch_set": name,
                    "log": rollout.name,
                    "state_stamp_ns": step_stamp(step),
                    "state_control_step": step,
                    "candidate": k,
                    "candidate_kind": f"{policy.policy_id} #{k}",
                    "chunk": chunk.tolist(),
                    "continuation_policy": reference.policy_id,
                    "remaining_control_steps": MAX_STEPS - step,
                    "repeats": spec.repeats,
                    "successes": successes,
                    "success_rate": successes / spec.repeats,
                }
            )
    return rows
