"""Recorded corpora made here, written with the real log writers.

Takes: a corpus spec (seeds, policies, rounds, branch settings). Gives: robot logs in the
formats users record (ROS1 ``.bag``, ROS2 sqlite3 / MCAP; :mod:`.log_writer` over rosbags'
writers), outcome sidecars and same-state branch tables, which then go through the same
ingest and restore as any user's logs.

* :mod:`.peg_insert` - MetaWorld ``peg-insert-side-v3`` rollouts with real physics, real
  outcomes and real branches (the ``[sim]`` extra; the bundled sample was made with it): the
  simulator, its policies and its rollouts; the robot's log of a rollout in
  :mod:`.peg_insert_log`; same-state branches in :mod:`.peg_insert_branches`; a whole corpus
  (``fierce sim generate``) in :mod:`.peg_insert_corpus`.
* :mod:`.reaching` - a scripted two-link reaching log with known ground truth, for tests and
  benchmarks (no simulator needed).
"""
