"""Dataset: the canonical tables, parent-level splits, Parquet shards and the manifest.

Takes: restored episodes and step tables (work files of :mod:`fierce_data.restore`), a split
spec and optional same-state branch tables. Gives: a dataset directory (layout in
:mod:`.shards`): ``<split>/episodes.parquet``, ``<split>/steps-NNNNN.parquet``,
``splits.parquet``, ``quarantine.parquet``, ``branches.parquet`` and ``manifest.json`` written
last, byte-identical for the same inputs.

* :mod:`.schema` - the versioned Arrow schemas (episode, step, branch tables).
* :mod:`.split` - deterministic parent-level splits and the leakage check.
* :mod:`.shards` - atomic writes, shard writer, manifest reading.
* :mod:`.branches` - links branch rows to their parent state (parent id, split, step).
* :mod:`.writer` - packs work files into the dataset directory.
"""
