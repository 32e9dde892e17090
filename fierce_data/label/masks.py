"""``fierce masks``: how often each loss is masked in a sample directory, and why."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from .rules import LOSSES
from .schema import REASON_SEPARATOR


def mask_table(samples: Path) -> pl.DataFrame:
    """Per source, split and sample kind: samples, the rate of each mask, and the reasons
    counted (``fierce masks``)."""
    frame = pl.scan_parquet(samples / "*" / "samples-*.parquet").select(
        "source",
        "split",
        "sample_kind",
        *[f"mask_{loss}" for loss in LOSSES],
        *[f"reason_{loss}" for loss in LOSSES],
    )
    rates = (
        frame.group_by("source", "split", "sample_kind")
        .agg(
            pl.len().alias("samples"),
            *[pl.col(f"mask_{loss}").cast(pl.Float64).mean().alias(loss) for loss in LOSSES],
        )
        .sort("source", "split", "sample_kind")
        .collect()
    )
    return rates


def reason_counts(samples: Path) -> pl.DataFrame:
    """(source, split, loss, reason, samples) for every masked loss; a sample masked for
    several reasons counts once under each."""
    frame = pl.scan_parquet(samples / "*" / "samples-*.parquet")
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
