"""Label: restored, audited episodes (and matched action-free videos) in, sample shards out.

Takes: a dataset directory with its audit findings, a label config and optionally a matched
Robometer corpus. Gives: a sample directory (``<split>/samples-NNNNN.parquet``,
``preferences.parquet``, ``matches.parquet``, ``manifest.json``) in which every sample carries
its targets and, per evaluator loss, ``mask_<loss>`` and ``reason_<loss>``.

* :mod:`.rules` - the mask rules and progress targets (the one place a mask rule goes).
* :mod:`.trajectories` - the unit samples are cut from: one camera view of one trajectory.
* :mod:`.ranking` - ranking pairs from same-state branches (Wilson bounds).
* :mod:`.corpus` - corpus videos joining their matched parent, or their own parent.
* :mod:`.samples` - windows, trajectory samples, derived preference samples, pairs, shards.
"""
