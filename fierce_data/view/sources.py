"""Which directory ``fierce view`` and ``fierce report`` were given, verified before reading.

A restored dataset is read alone. A sample directory is read with the dataset it was labelled
from: the one its manifest names (``dataset``) unless another is given, and only when that
dataset's run key is the one the samples were cut from (``dataset_run_key``), so labels are
never shown beside steps they were not made from. A reward table (``fierce rl relabel``) is
read with the sample directories its manifest lists, each only while its manifest is the one
the rewards were computed from (``manifest_sha256``): the first whose dataset holds the
parent asked for, with that dataset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from ..dataset.shards import MANIFEST
from ..dataset.verify import ensure_verified, read_manifest
from ..errors import FierceError
from ..hashing import sha256_file
from ..label.manifest import read_sample_manifest


class ViewError(FierceError, ValueError):
    """A directory, episode or score that cannot be shown; the message names which."""


@dataclass(frozen=True)
class Sources:
    """A verified dataset (its manifest) and, when given one, a verified sample directory and
    a verified reward table computed from it."""

    dataset: Path
    manifest: dict
    samples: Path | None = None
    sample_manifest: dict | None = None
    rewards: Path | None = None


def directory_kind(directory: Path) -> str:
    """``dataset``, ``samples`` or ``rewards``, from the directory's manifest (ViewError when
    it has no manifest of these kinds)."""
    path = directory / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ViewError(
            f"{directory}: no {MANIFEST}; not a fierce dataset or sample directory"
        ) from None
    except (OSError, ValueError) as err:
        raise ViewError(f"{path}: unreadable: {err}") from None
    if isinstance(manifest, dict) and manifest.get("format") == "fierce-dataset":
        return "dataset"
    if isinstance(manifest, dict) and manifest.get("table") in ("samples", "rewards"):
        return manifest["table"]
    raise ViewError(
        f"{directory}: {MANIFEST} is not a dataset's, a sample directory's or a reward table's"
    )


def open_sources(
    directory: Path, dataset: Path | None = None, parent_id: str | None = None
) -> Sources:
    """The dataset, samples and rewards ``directory`` stands for, each verified against its
    manifest. ``dataset`` replaces the dataset a sample directory's manifest names (a moved
    dataset); given with a dataset ``directory``, it is a usage error. For a reward table,
    ``parent_id`` picks the sample directory (the first listed when None)."""
    kind = directory_kind(directory)
    if kind == "dataset":
        if dataset is not None:
            raise ViewError(f"{directory} is a dataset: --dataset goes with a sample directory")
        return Sources(directory, read_manifest(directory))
    if kind == "rewards":
        return _reward_sources(directory, dataset, parent_id)
    return _sample_sources(directory, dataset)


def _reward_sources(rewards: Path, dataset: Path | None, parent_id: str | None) -> Sources:
    ensure_verified(rewards)
    listed = json.loads((rewards / MANIFEST).read_text()).get("samples") or []
    if not listed:
        raise ViewError(f"{rewards}: its manifest lists no sample directory")
    found = []
    for entry in listed:
        samples = Path(entry["path"])
        if not (samples / MANIFEST).is_file():
            raise ViewError(f"{rewards} was computed from {samples}, which holds no samples now")
        if sha256_file(samples / MANIFEST) != entry["manifest_sha256"]:
            raise ViewError(f"{rewards} was computed from other samples than {samples} holds now")
        found.append(replace(_sample_sources(samples, dataset), rewards=rewards))
        if parent_id is None or _holds(found[-1].dataset, parent_id):
            return found[-1]
    return found[0]  # none holds it: the first dataset says why (not an episode, quarantined)


def _holds(dataset: Path, parent_id: str) -> bool:
    import polars as pl

    episodes = pl.scan_parquet(dataset / "*" / "episodes.parquet")
    return not episodes.filter(pl.col("parent_id") == parent_id).head(1).collect().is_empty()


def _sample_sources(directory: Path, dataset: Path | None) -> Sources:
    sample_manifest = read_sample_manifest(directory)
    if dataset is None:
        named = sample_manifest.get("dataset")
        if not named:
            raise ViewError(f"{directory}: its manifest names no dataset; pass --dataset")
        dataset = Path(named)
        if not (dataset / MANIFEST).is_file():
            raise ViewError(
                f"{directory} was labelled from {dataset}, which holds no dataset now; "
                "pass --dataset DIR"
            )
    manifest = read_manifest(dataset)
    if manifest.get("run_key") != sample_manifest.get("dataset_run_key"):
        raise ViewError(
            f"{directory} was labelled from another restore than {dataset} holds now "
            f"(run key {sample_manifest.get('dataset_run_key')}, not {manifest.get('run_key')})"
        )
    return Sources(dataset, manifest, directory, sample_manifest)
