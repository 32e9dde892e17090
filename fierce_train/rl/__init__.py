"""RL: the specialist, refined with rewards relabelled by frozen evaluator snapshots.

Takes: sample directories (the replay) and an evaluator snapshot of :mod:`fierce_train.evaluator`.
Gives: reward tables (``fierce rl relabel``: every decision transition with its reward terms, or
the reason it is excluded), a specialist checkpoint (BC with lerobot's actor, then TD3+BC on the
frozen BC encoder's features) and refinement runs on the simulator (``fierce rl refine``:
``RUN/round-KKK/`` and ``run.json``). Imports ``data`` and ``evaluator``, not ``evaluation``.

* :mod:`.relabel` - rewards of the decision transitions from one frozen snapshot.
* :mod:`.oracle` - the simulator's own shaped reward per transition (a benchmark condition).
* :mod:`.replay` - the reward tables as frames, states and native chunks; the command scale.
* :mod:`.learner` - the critic ensemble, its Bellman target and the BC-regularized actor step.
* :mod:`.specialist` - the actor, its BC, its frozen features and the checkpoint format.
* :mod:`.refine` - the rounds: collect, restore, audit, label, refresh, relabel, update.
"""
