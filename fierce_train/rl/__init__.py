"""RL: the specialist, refined with rewards relabelled by frozen evaluator snapshots.

Takes: sample directories (the replay) and an evaluator snapshot of :mod:`fierce_train.evaluator`.
Gives: reward tables (``fierce rl relabel``: every decision transition with its reward terms, or
the reason it is excluded), a specialist checkpoint (BC, then RLPD-style SAC with lerobot's
actor and learner) and refinement runs on the simulator (``fierce rl refine``: ``RUN/round-KKK/``
and ``run.json``). Imports ``data`` and ``evaluator``, not ``evaluation``.

* :mod:`.relabel` - rewards of the decision transitions from one frozen snapshot.
* :mod:`.replay` - the reward tables as SAC batches; the native command scale.
* :mod:`.specialist` - the actor and its learner, the checkpoint format.
* :mod:`.refine` - the rounds: collect, restore, audit, label, refresh, relabel, update.
"""
