"""Ingest: read what robots and corpora recorded, in their own formats, without their toolchains.

Takes: ROS1 ``.bag``, ROS2 bag directories (sqlite3 or MCAP), bare ``.mcap`` files, RLDS / TFDS
directories (TFRecord shards of ``tf.train.Example``), LeRobot v3.0 datasets, Robometer corpora
(RBM-1M tables and MP4s), and outcome sidecars; plus the source config that says which topic
or feature means what. Gives: typed :class:`~fierce_data.ingest.ros_streams.Stream` objects
(integer-nanosecond stamps, one value per message, nothing aligned or filled), episodes of
step-synchronous datasets as the same streams (:mod:`~fierce_data.ingest.array_streams`),
corpus trajectories (:func:`~fierce_data.ingest.robometer.open_robometer`; the RBM-1M layout in
:mod:`.robometer_rbm`, the LeRobot export in :mod:`.robometer_lerobot`, the label normalizer in
:mod:`.robometer_labels`, the corpus and trajectory records with their video decoder in
:mod:`.robometer_corpus`) and validated sidecars.

Every reader raises its own error class naming the file (and record or episode) it could not
read; the restore stage turns those into quarantine records. Nothing here interprets a value:
units, conventions and outcomes are decided in :mod:`fierce_data.restore`.

Where a new format goes: one module here that yields streams (or episodes as arrays) and one
error class; then a restore function for it in :mod:`fierce_data.restore` (docs/design.md).
"""
