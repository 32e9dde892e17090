"""Preference pairs, planned from trajectory metadata before any frame is read.

Preference pairs (``preferences.parquet``) name a chosen and a rejected sample of the same
split. Every sample of a parent has the parent's split (action-free videos take the split of
their matched parent, or their own parent-level split when unmatched).
"""

from __future__ import annotations

import random
from collections import defaultdict
from dataclasses import dataclass, field

from ..dataset.split import normalize_task
from .rules import DOUBTS, LabelConfig
from .schema import DERIVED_KINDS, sample_id
from .trajectories import TrajectoryInfo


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
