"""Label: restored, audited episodes (and matched action-free videos) in, sample shards out.

Takes: a dataset directory with its audit findings, a label config and optionally a matched
Robometer corpus. Gives: a sample directory (``<split>/samples-NNNNN.parquet``,
``preferences.parquet``, ``matches.parquet``, ``manifest.json``) in which every sample carries
its targets and, per evaluator loss, ``mask_<loss>`` and ``reason_<loss>``.

* :mod:`.rules` - the mask rules and progress targets (the one place a mask rule goes).
* :mod:`.trajectories` - the unit samples are cut from: one camera view of one trajectory.
* :mod:`.ranking` - ranking pairs from same-state branches (Wilson bounds).
* :mod:`.corpus` - corpus videos joining their matched parent, or their own parent.
* :mod:`.schema` - the sample and preference-pair tables, column by column; the sample kinds.
* :mod:`.pairs` - preference pairs, planned from trajectory metadata (never across splits).
* :mod:`.samples` - the sample builder: one trajectory's windows, trajectory samples and
  derived preference samples, and where each rule of :mod:`.rules` is applied to them.
* :mod:`.run` - ``fierce label``: :func:`~.run.label_dataset`, work items through the engine,
  shards, ``preferences.parquet``, ``matches.parquet`` and the manifest.
* :mod:`.masks` - ``fierce masks``: mask rates and reasons counted over a sample directory.
* :mod:`.manifest` - :func:`~.manifest.read_sample_manifest`, how every later stage opens a
  sample directory (verified first).
"""
