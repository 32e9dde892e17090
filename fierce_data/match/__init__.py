"""Match: find the parent episode of an action-free trajectory (a Robometer video) among
restored fierce datasets, and align its frames to the parent's steps.

Takes: corpus trajectories (:mod:`fierce_data.ingest.robometer`), restored dataset directories
and a data-source -> source mapping. Gives: one :class:`~.matcher.MatchRecord` per trajectory
(parent, split, per-frame parent step and confidence, or the reason it was not accepted),
written by the label stage as ``matches.parquet``; and a reusable parent index file.

The pipeline inside, one module each: :mod:`.fingerprint` (perceptual hashes) ->
:mod:`.index` (every parent frame hashed once; :mod:`.disk_index` on disk) -> :mod:`.query`
(a trajectory's hashes, its search window chosen on a probe) -> :mod:`.candidates` (source
and task) -> :mod:`.search` (pre-scores, the window and crop of each shortlisted parent) ->
:mod:`.alignment` (dynamic program over frames x steps) -> :mod:`.matcher` (confidence,
acceptance, the record of one trajectory) -> :mod:`.corpus` (a whole corpus, in worker
processes; near-duplicates grouped) -> :mod:`.table` (the match table and its summary).
"""
