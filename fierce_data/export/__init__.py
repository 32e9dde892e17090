"""Export: a restored dataset (and optionally its labels) in other tools' formats.

Takes: a dataset directory and, optionally, the sample directory labelled from it. Gives: a
LeRobot v3.0 dataset that lerobot loads (:mod:`.lerobot`): every episode put on lerobot's
``i / fps`` frame grid, labels and outcomes as extra features.
"""
