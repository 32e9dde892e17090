"""Evaluation: held-out executions scored by evaluator snapshots, and the paper's metrics of them.

Takes: snapshots of :mod:`fierce_train.evaluator` and a sample directory (its held-out and
calibration splits, read through :mod:`fierce_train.data`). Gives: per evaluator and per
trivial baseline the failure, progress, calibration and candidate-ranking metrics
(``fierce evaluate``: the results as JSON, optionally a plot). Imports ``data`` and ``evaluator``.

* :mod:`.metrics` - every metric as a small numpy function with its exact definition.
* :mod:`.evaluate` - the scoring of the executions, the baselines and the table.
"""
