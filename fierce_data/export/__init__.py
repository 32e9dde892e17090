"""Export: a restored dataset (and optionally its labels) in other tools' formats.

Takes: a dataset directory and, optionally, the sample directory labelled from it. Gives: a
LeRobot v3.0 dataset that lerobot loads: every episode put on lerobot's ``i / fps`` frame grid,
labels and outcomes as extra features.

* :mod:`.lerobot` - :func:`~.lerobot.export_lerobot`: the checks and plan of an export, its
  staging directory renamed into place when complete, ``meta/fierce_*`` and ``info.json``'s
  splits.
* :mod:`.grid` - every episode put on the ``i / fps`` grid (zero-order hold), trimmed or
  skipped where LeRobot cannot hold it.
* :mod:`.features` - the LeRobot feature set (lerobot's own and the ``fierce.*`` features).
* :mod:`.labels` - the label join: each frame gets its decision window's labels.
* :mod:`.writers` - the ``direct`` writer (pyarrow, PyAV, lerobot's metadata) and lerobot's
  own (``lerobot``, ``lerobot-png``).
"""
