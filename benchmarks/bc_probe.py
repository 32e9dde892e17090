"""Behaviour-cloning probe: does the specialist's BC initialization, fitted on the
demonstrator's successful rollouts, solve MetaWorld peg-insert-side — from the camera frame and
proprio state as deployed, and with the peg and hole positions added to the state (what the
frame has to be made to tell)?

    python benchmarks/bc_probe.py [--demos 100] [--steps 2000,10000] [--eval 20]
                                  [--image-size 48] [--privileged] [--seed 0]

Demonstrations: rollouts of the corpus's reference policy (the scripted plan with its action
noise, at a speed drawn per rollout as the corpus does) on the tasks of ``--seed``, recorded
at every decision exactly as a learned policy would see it (the latest 64 px camera frame as
logged, the canonical proprio state) with the native chunk it sent; the first ``--demos``
successful ones are kept. Each condition and ``--steps`` budget is a fresh
:class:`~fierce_train.rl.specialist.Specialist` (``image_size``, the grid's actor) fitted with
``behaviour_clone`` and evaluated on ``--eval`` tasks of
the refinement loop's evaluation seed range with mean chunks. Baselines on the same tasks: the
demonstrator itself and a policy that sends zeros (a constant). Prints successes per condition
and budget, and the final BC loss.

Measured (2026-12-18, 2 cores, ~40 BC steps/s; 100 successes in 193 rollouts, 2 218
decisions; the demonstrator 7/20, zeros 0/20). With budgets then fitted cumulatively (2 000,
then 8 000 more with Adam and the batch order restarted): from the frame 1/20 and 3/20, with
the positions 2/20 and 4/20. A fresh 10 000-step fit from the frame: **8/20**, the
demonstrator's rate; continued to 30 000 steps (restarted the same way) 3/20, its loss
(a Gaussian NLL) down to -0.26: the spread shrinks and it overfits. So the count varies by
several tasks with the fit's details, as 20 tasks vary by about 2; one fit per budget is what
the probe now does.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.sim.peg_insert import (  # noqa: E402
    CorpusSpec,
    PegInsertSim,
    PolicySpec,
    policy_chunk,
    reference_policy,
    run_rollout,
)
from fierce_train.rl.config import SpecialistConfig  # noqa: E402
from fierce_train.rl.refine import EVAL_SEED  # noqa: E402
from fierce_train.rl.replay import Replay  # noqa: E402
from fierce_train.rl.specialist import Specialist  # noqa: E402

CAMERA = 64  # the camera of the collected logs (RefineConfig.image_size)


def privileged(sim: PegInsertSim) -> np.ndarray:
    """The peg's position and the hole's (m): what the frame must show the policy."""
    return np.concatenate([sim.obs[4:7], sim.env._target_pos]).astype(np.float32)


def demonstrations(count: int, seed: int, size: int, with_positions: bool) -> tuple[Replay, int]:
    """The first ``count`` successful demonstrator rollouts as a replay of their decisions;
    and how many rollouts that took."""
    spec = CorpusSpec(seed=seed, rollouts=count, image_size=CAMERA, interventions=())
    policy = reference_policy(spec)
    sim = PegInsertSim(CAMERA, seed)
    frames, states, actions, index = [], [], [], 0
    while len(actions) < count and index < 10 * count:
        rng = np.random.default_rng([seed, index, 7])
        speed = float(rng.uniform(*policy.speed))
        decisions = []

        def demonstrator(frame, state, rng=rng, speed=speed, decisions=decisions):
            chunk = policy_chunk(sim, policy, speed, spec.horizon, rng)
            extra = privileged(sim) if with_positions else np.zeros(0, np.float32)
            image = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
            decisions.append((image, np.concatenate([state, extra]), chunk.ravel()))
            return chunk

        rollout = run_rollout(sim, spec, index, planner=(policy, demonstrator))
        index += 1
        if rollout.success:
            frames.append([d[0] for d in decisions])
            states.append([d[1] for d in decisions])
            actions.append([d[2] for d in decisions])
    f, s, a = _flat(frames, np.uint8), _flat(states, np.float32), _flat(actions, np.float32)
    n = len(a)
    replay = Replay(f, f, s, s, np.clip(a, -1, 1), np.zeros(n, np.float32), np.ones(n), np.ones(n))
    return replay, index


def _flat(parts: list[list], dtype) -> np.ndarray:
    return np.asarray([x for part in parts for x in part], dtype)


def evaluate(act, episodes: int, seed: int, with_positions: bool = False) -> int:
    """Successes of ``act(frame, state) -> chunk`` (or of the demonstrator, ``act`` None) on
    the evaluation tasks of ``seed``."""
    spec = CorpusSpec(seed=EVAL_SEED + seed, rollouts=episodes, image_size=CAMERA, interventions=())
    sim = PegInsertSim(CAMERA, spec.seed)
    successes = 0
    for index in range(episodes):
        if act is None:  # the demonstrator, as the corpus runs it
            rollout = run_rollout(sim, replace(spec, policies=(reference_policy(spec),)), index)
        else:

            def planner(frame, state):
                extra = privileged(sim) if with_positions else np.zeros(0, np.float32)
                return act(frame, np.concatenate([state, extra]))

            rollout = run_rollout(sim, spec, index, planner=(PolicySpec("probe", 0, 0.0), planner))
        successes += rollout.success
    return successes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--steps", default="2000,10000", help="BC budgets, each fitted afresh")
    parser.add_argument("--eval", type=int, default=20)
    parser.add_argument("--image-size", type=int, default=48)
    parser.add_argument("--privileged", action="store_true", help="also with the positions")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    budgets = [int(s) for s in args.steps.split(",")]
    rows = [
        ("demonstrator", "-", evaluate(None, args.eval, args.seed), "-"),
        ("zeros", "-", evaluate(lambda f, s: np.zeros((8, 4)), args.eval, args.seed), "-"),
    ]
    for with_positions in (False, True) if args.privileged else (False,):
        start = time.perf_counter()
        demos, tried = demonstrations(args.demos, args.seed, args.image_size, with_positions)
        name = "BC, frame + state" + (" + peg and hole" if with_positions else "")
        print(f"{name}: {len(demos)} decisions of {args.demos} successes in {tried} rollouts "
              f"({time.perf_counter() - start:.0f} s)")  # fmt: skip
        config = SpecialistConfig(
            image_size=args.image_size, state_dim=demos.states.shape[1], seed=args.seed
        )
        for budget in budgets:  # a fresh fit per budget (behaviour_clone restarts Adam)
            start = time.perf_counter()
            specialist = Specialist(config)
            losses = specialist.behaviour_clone(demos, budget)
            wins = evaluate(specialist.act, args.eval, args.seed, with_positions)
            rows.append((name, budget, wins, f"{losses[-1]:.3f}"))
            print(f"  {budget} steps: {wins}/{args.eval} ({time.perf_counter() - start:.0f} s)")
    print(f"\n| policy | BC steps | successes / {args.eval} | final BC loss |")
    print("|---|---|---|---|")
    for name, steps, wins, loss in rows:
        print(f"| {name} | {steps} | {wins} | {loss} |")


if __name__ == "__main__":
    main()
