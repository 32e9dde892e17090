"""Data: the sample shards of the label stage as torch datasets of decoded tensors.

Takes: a sample directory (``fierce_data.label``: ``<split>/samples-NNNNN.parquet``,
``preferences.parquet``, ``manifest.json``, verified before it is read) and optionally its frame
cache. Gives: :class:`~.datasets.SampleStream` (the samples of one or more splits, decoded, or
collated batches of them) and :class:`~.datasets.PreferencePairs` (the pairs of a split with
both samples decoded), sharded across DataLoader workers and ranks; :func:`~.batching.collate`
batches either. Imports no other package of fierce_train.

* :mod:`.fields` - the field contract: the columns read, what a mask promises, the decoded
  sample's keys and shapes, :class:`~.fields.SampleDataError`.
* :mod:`.directory` - the shards of each split, the chunk and state widths to pad to.
* :mod:`.decoder` - a shard row -> a decoded sample (the reference decoder).
* :mod:`.columns` - a row group decoded column by column (the fast path, equal to the rows').
* :mod:`.batching` - :func:`~.batching.collate`, the batch that crosses a worker's queue.
* :mod:`.sharding` - which consumer (rank x worker) takes which samples of an epoch.
* :mod:`.datasets` - the two datasets.
* :mod:`.frame_cache` - decoded frames kept beside the shards (``fierce train cache``).
"""
