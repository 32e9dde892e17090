"""``fierce masks``: how often each loss is masked in a sample directory, and why.

A sample directory without sample shards (every parent quarantined, a dataset with no
episode) gives empty tables, not an error.
"""

from __future__ import annotations

from pathlib import Path

import polars as pl

from .rules import LOSSES
from .schema import REASON_SEPARATOR, SAMPLE_SCHEMA

_COLUMNS = (
    "source",
    "split",
    "sample_kind",
    *[f"mask_{loss}" for loss in LOSSES],
    *[f"reason_{loss}" for loss in LOSSES],
)


def _samples(samples: Path) -> pl.LazyFrame:
    """The mask columns of every sample shard (none: an empty frame of those columns)."""
    shards = sorted(samples.glob("*/samples-*.parquet"))
    if not shards:
        empty = pl.from_arrow(SAMPLE_SCHEMA.empty_table().select(list(_COLUMNS)))
        return empty.lazy()
    return pl.scan_parquet(shards).select(*_COLUMNS)


def mask_table(samples: Path) -> pl.DataFrame:
    """Per source, split and sample kind: samples, the rate of each mask, and the reasons
    counted (``fierce masks``)."""
    return (
        _samples(samples)
        .group_by("source", "split", "sample_kind")
        .agg(
            pl.len().alias("samples"),
            *[pl.col(f"mask_{loss}").cast(pl.Float64).mean().alias(loss) for loss in LOSSES],
        )
        .sort("source", "split", "sample_kind")
        .collect()
    )


def reason_counts(samples: Path) -> pl.DataFrame:
    """(source, split, loss, reason, samples) for every masked loss; a sample masked for
    several reasons counts once under each."""
    frame = _samples(samples)
    parts = [
        frame.filter(pl.col(f"mask_{loss}") == 0)
        .select("source", "split", pl.col(f"reason_{loss}").str.split(REASON_SEPARATOR))
        .explode(f"reason_{loss}")
        .group_by("source", "split", pl.col(f"reason_{loss}").alias("reason"))
        .agg(pl.len().alias("samples"))
        .with_columns(pl.lit(loss).alias("loss"))
        .select("source", "split", "loss", "reason", "samples")
        for loss in LOSSES
    ]
    return pl.concat(parts).sort("source", "split", "loss", "reason").collect()
