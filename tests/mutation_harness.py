"""A mutation harness: damaged copies of real inputs through ``restore`` in worker processes,
each with a time limit, classified against the clean run; and damaged copies of a restored
dataset through ``label``, each verified clean first and damaged with its modification time
kept (what the label stage reads must be what the manifest lists).

Inputs (all written by the real writers, or recorded elsewhere): a ROS1 bag, ROS2 sqlite3 and
MCAP bags, a bare MCAP written by the ``mcap`` package (chunk CRCs), the Bridge RLDS shard
(record CRCs), a LeRobot v3.0 dataset written by lerobot (with ``--lerobot``), outcome
sidecars and source configs; and the dataset the ROS1 bag restores to, for ``label``.
Mutations: a flipped bit, a truncation, a zeroed range and a duplicated range, at random
offsets of a random file of the input (of a file the dataset's manifest lists).

Every result is one of:

* ``crash`` - ``restore`` (or ``load_config``) raised anything but a ``ConfigError`` (a
  damaged config is refused naming the key, when read or when its paths meet the data), or
  ``label`` anything but a ``VerifyError``;
* ``hang`` - it ran past the time limit;
* ``accounting`` - restored + quarantined != candidates, or an input restored to nothing
  without a quarantine record;
* ``silent_wrong`` - nothing was quarantined but the restored content differs from the clean
  run, where the format carries a checksum (RLDS records, CRC'd MCAP chunks, a dataset's
  sha256 manifest) or a count (the number of steps changed while the format declares its
  message counts);
* ``quarantined`` (the damage was found; for ``label``, the dataset refused naming the
  file), ``identical`` (it did not matter: padding, an
  unused field) or ``changed_unprotected`` (a value changed where the format carries no
  checksum: undetectable by design, counted but not a failure).

``python -m tests.mutation_harness --count 600`` prints the table; ``tests/test_mutation.py``
runs a small sample by default and the full count under ``-m slow``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import random
import shutil
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BRIDGE = ROOT / "tests" / "fixtures" / "rlds" / "bridge_dataset" / "1.0.0"
FAILURES = ("crash", "hang", "accounting", "silent_wrong")
OUTCOMES = (*FAILURES, "quarantined", "identical", "changed_unprotected")
EPISODE_COLUMNS = (
    "task",
    "num_steps",
    "num_valid_steps",
    "t_max_steps",
    "outcome",
    "outcome_verified",
    "termination",
    "policy_id",
    "collection_round",
)


@dataclass(frozen=True)
class Base:
    """A clean input: ``path`` is what restore is given, ``files`` what may be mutated."""

    name: str
    path: Path
    config: Path
    files: tuple[Path, ...]
    checksummed: bool  # the format carries a checksum over every value
    counted: bool  # the format declares how many messages / steps it holds
    stage: str = "restore"  # or "label": the input is a restored dataset


def build_bases(root: Path, lerobot: bool = False) -> list[Base]:
    from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

    from .conftest import rewrite_with_mcap_writer

    reaching = ROOT / "manifests" / "sources" / "example_reaching.yaml"
    bases = []
    for fmt in ("ros1", "ros2_sqlite3", "ros2_mcap"):
        directory = root / fmt
        directory.mkdir(parents=True)
        log = write_reaching_log(directory, "log", fmt, ReachingEpisode(seed=3, duration_s=2))
        files = (log,) if log.is_file() else tuple(sorted(p for p in log.iterdir()))
        bases.append(Base(fmt, log, reaching, files, False, True))
    directory = root / "mcap_crc"
    directory.mkdir()
    bare = directory / "log.mcap"
    rewrite_with_mcap_writer(next(bases[2].path.glob("*.mcap")), bare)
    shutil.copy(bases[2].path.parent / "log.outcome.yaml", directory / "log.outcome.yaml")
    bases.append(Base("mcap_crc", bare, reaching, (bare,), True, True))
    sidecar = bases[0].path.parent / "log.outcome.yaml"
    bases.append(Base("sidecar", bases[0].path, reaching, (sidecar,), False, False))
    config_copy = root / "config" / "example_reaching.yaml"
    config_copy.parent.mkdir()
    shutil.copy(reaching, config_copy)
    bases.append(Base("config", bases[0].path, config_copy, (config_copy,), False, False))
    rlds = root / "rlds" / "bridge_dataset" / "1.0.0"
    shutil.copytree(BRIDGE, rlds)
    bridge_config = ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"
    rlds_files = tuple(sorted(p for p in rlds.iterdir()))
    bases.append(Base("rlds", rlds, bridge_config, rlds_files, True, True))
    if lerobot:
        from .lerobot_dataset import LEROBOT_CONFIG, write_lerobot_dataset

        dataset = write_lerobot_dataset(root / "lerobot" / "pushing")
        config = root / "lerobot.yaml"
        config.write_text(LEROBOT_CONFIG)
        files = tuple(sorted(p for p in dataset.rglob("*") if p.is_file()))
        bases.append(Base("lerobot", dataset, config, files, False, True))
    from fierce_data.restore.run import restore
    from fierce_data.source_config import load_config

    dataset = root / "dataset" / "dataset"
    restore([bases[0].path], load_config(reaching), dataset)
    listed = json.loads((dataset / "manifest.json").read_text())["files"]
    files = tuple(dataset / entry["path"] for entry in listed)
    bases.append(Base("dataset", dataset, reaching, files, True, False, "label"))
    return bases


def mutate(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """One damage of ``data`` and how it was made."""
    if not data:
        return b"\x00", "filled an empty file"
    kind = rng.choice(("flip", "truncate", "zero", "duplicate"))
    at = rng.randrange(len(data))
    if kind == "flip":
        bit = rng.randrange(8)
        out = bytearray(data)
        out[at] ^= 1 << bit
        return bytes(out), f"flipped bit {bit} at {at}"
    if kind == "truncate":
        return data[:at], f"truncated to {at} bytes"
    size = rng.choice((1, 16, 64, 300, 4096))
    end = min(at + size, len(data))
    if kind == "zero":
        return data[:at] + bytes(end - at) + data[end:], f"zeroed {size} at {at}"
    return data[:end] + data[at:end] + data[end:], f"duplicated {size} at {at}"


def content_digest(dataset: Path) -> str:
    """What a restore gave, without what depends on where the input was or its bytes' hash:
    every step column but ids, and the episode columns that carry labels."""
    import polars as pl

    digest = hashlib.sha256()
    for split in sorted(p for p in dataset.iterdir() if (p / "episodes.parquet").exists()):
        episodes = pl.read_parquet(split / "episodes.parquet").sort("episode_index")
        digest.update(episodes.select(EPISODE_COLUMNS).write_json().encode())
        for shard in sorted(split.glob("steps-*.parquet")):
            steps = pl.read_parquet(shard)
            steps = steps.drop([c for c in steps.columns if c == "parent_id"])
            digest.update(steps.hash_rows().to_numpy().tobytes())
    return digest.hexdigest()


def samples_digest(samples: Path) -> str:
    """What a label run gave: every sample row, in file order."""
    import polars as pl

    digest = hashlib.sha256()
    for shard in sorted(samples.glob("*/samples-*.parquet")):
        digest.update(pl.read_parquet(shard).hash_rows().to_numpy().tobytes())
    return digest.hexdigest()


def _label_case(path: str, out: str) -> dict:
    """In a worker process: label one dataset; refused (VerifyError) or a digest."""
    from fierce_data.dataset.verify import VerifyError
    from fierce_data.label.run import label_dataset

    try:
        report = label_dataset(Path(path), Path(out))
    except VerifyError as err:
        return {"refused": str(err)}
    return {"episodes": sum(report.samples.values()), "digest": samples_digest(Path(out))}


def _case(stage: str, path: str, config: str, out: str) -> dict:
    """In a worker process: one case of ``stage``; whatever escapes it is a crash."""
    try:
        if stage == "label":
            return _label_case(path, out)
        return _restore_case(path, config, out)
    except BaseException:  # noqa: BLE001 - the harness reports whatever escaped
        return {"crash": traceback.format_exc(limit=-4)}


def _restore_case(path: str, config: str, out: str) -> dict:
    """Restore one input; counts, quarantine records and a digest."""
    import polars as pl

    from fierce_data.restore.run import restore
    from fierce_data.source_config import ConfigError, load_config

    try:  # a bad config is refused when read, or when its paths meet the data
        report = restore([Path(path)], load_config(Path(config)), Path(out))
    except ConfigError as err:
        return {"config_error": str(err)}
    quarantine = pl.read_parquet(Path(out) / "quarantine.parquet")
    return {
        "candidates": report.candidates,
        "episodes": report.episodes,
        "quarantine": sorted(
            (Path(r["input_path"]).name, r["episode_key"], r["stage"], r["reason"])
            for r in quarantine.iter_rows(named=True)
        ),
        "steps": report.steps,
        "digest": content_digest(Path(out)),
    }


class Runner:
    """Worker processes that run cases; one that gives no result within ``timeout``
    seconds is a hang, and its pool is replaced."""

    def __init__(self, workers: int, timeout: float):
        self.workers, self.timeout = workers, timeout
        self.context = multiprocessing.get_context("forkserver")
        self.pool = self.context.Pool(workers)

    def map(self, cases: list[tuple[str, Path, Path, Path]]):
        """Yield one result per (stage, input, config, out) case, in order."""
        pending = [self.pool.apply_async(_case, tuple(map(str, case))) for case in cases]
        for n, future in enumerate(pending):
            try:
                yield future.get(self.timeout)
            except multiprocessing.TimeoutError:
                yield {"hang": True}
                self.pool.terminate()
                self.pool = self.context.Pool(self.workers)
                rest = cases[n + 1 :]
                yield from self.map(rest)
                return

    def close(self) -> None:
        self.pool.terminate()


def classify(base: Base, result: dict, clean: dict) -> str:
    if result.get("hang"):
        return "hang"
    if "crash" in result:
        return "crash"
    if "config_error" in result:
        return "quarantined"  # a bad config is refused with a ConfigError naming the key
    if "refused" in result:
        return "quarantined"  # a dataset whose files fail its manifest, refused by name
    if base.stage == "label":
        return "identical" if result["digest"] == clean["digest"] else "silent_wrong"
    if (
        result["candidates"] == 0
        or result["episodes"] + len(result["quarantine"]) != result["candidates"]
    ):
        return "accounting"
    if set(result["quarantine"]) - set(clean["quarantine"]):  # a record the clean run lacks
        return "quarantined"
    if result["digest"] == clean["digest"]:
        return "identical"
    if base.checksummed or (base.counted and result["steps"] != clean["steps"]):
        return "silent_wrong"
    return "changed_unprotected"


def _case_input(base: Base, case_dir: Path) -> tuple[Path, Path, Path]:
    """A copy of the base input's directory (sidecars beside it included) and of its config
    in ``case_dir``: (input, config, copied directory)."""
    copy_dir = case_dir / base.path.parent.name
    shutil.copytree(base.path.parent, copy_dir)
    config = base.config
    if base.name == "config":
        config = case_dir / base.config.name
        shutil.copy(base.config, config)
    return copy_dir / base.path.name, config, copy_dir


def run(
    count: int,
    seed: int = 0,
    timeout: float = 60.0,
    workers: int = 2,
    lerobot: bool = False,
    root: Path | None = None,
    progress=None,
) -> dict:
    """Mutate ``count`` inputs (spread over the bases) and restore each; returns the counts
    per base and outcome, the failures with their mutation, and whether the clean inputs,
    restored again between the mutated ones, gave the same content every time."""
    from fierce_data.dataset.verify import ensure_verified

    rng = random.Random(seed)
    root = root or Path(tempfile.mkdtemp(prefix="fierce-mutation-"))
    bases = build_bases(root / "bases", lerobot=lerobot)
    runner = Runner(workers, timeout)
    try:
        clean_cases = [(b.stage, b.path, b.config, root / "clean" / b.name) for b in bases]
        clean = dict(zip([b.name for b in bases], runner.map(clean_cases), strict=True))
        for name, result in clean.items():
            if "digest" not in result or not result["episodes"]:
                raise RuntimeError(f"the clean {name} input did not restore: {result}")
        jobs, cases = [], []
        for n in range(count):
            base = bases[n % len(bases)]
            case_dir = root / "cases" / f"{n:04d}-{base.name}"
            path, config, copy_dir = _case_input(base, case_dir)
            if base.name == "config":
                target = config
            else:
                target = copy_dir / rng.choice(base.files).relative_to(base.path.parent)
            if base.stage == "label":  # checked clean first: the stamp must not pass the damage
                ensure_verified(path)
            before = target.stat()
            data, how = mutate(target.read_bytes(), rng)
            target.write_bytes(data)
            os.utime(target, ns=(before.st_atime_ns, before.st_mtime_ns))
            jobs.append((base, f"{target.name}: {how}"))
            cases.append((base.stage, path, config, case_dir / "out"))
            if n % 10 == 9:  # a clean copy every tenth case: the clean run must not drift
                rerun = bases[(n // 10) % len(bases)]
                rerun_dir = root / "reruns" / f"{n:04d}-{rerun.name}"
                path, config, _ = _case_input(rerun, rerun_dir)
                jobs.append((rerun, None))
                cases.append((rerun.stage, path, config, rerun_dir / "out"))
        results: dict[str, Counter] = defaultdict(Counter)
        failures, reruns, drifted = [], 0, []
        for done, ((base, how), result) in enumerate(zip(jobs, runner.map(cases), strict=True)):
            if how is None:
                reruns += 1
                if result.get("digest") != clean[base.name]["digest"]:
                    drifted.append(base.name)
            else:
                outcome = classify(base, result, clean[base.name])
                results[base.name][outcome] += 1
                if outcome in FAILURES:
                    detail = result.get("crash", "")[-600:]
                    failures.append({"base": base.name, "mutation": how, "outcome": outcome,
                                     "detail": detail})  # fmt: skip
            if progress:
                progress(done + 1, len(jobs))
    finally:
        runner.close()
    return {
        "root": str(root),
        "count": count,
        "by_base": {name: dict(counter) for name, counter in results.items()},
        "failures": failures,
        "clean_reruns": reruns,
        "clean_rerun_differences": drifted,
    }


def table(summary: dict) -> str:
    columns = OUTCOMES
    lines = ["| input | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    totals = Counter()
    for name, counts in sorted(summary["by_base"].items()):
        totals.update(counts)
        lines.append(f"| {name} | " + " | ".join(str(counts.get(c, 0)) for c in columns) + " |")
    lines.append("| **all** | " + " | ".join(str(totals.get(c, 0)) for c in columns) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--no-lerobot", action="store_true", help="skip the LeRobot input")
    parser.add_argument(
        "--record", action="store_true", help="write the table to docs/results/mutation.json"
    )
    args = parser.parse_args()
    start = time.monotonic()
    summary = run(args.count, args.seed, args.timeout, args.workers, not args.no_lerobot)
    print(table(summary))
    said = (
        f"{summary['count']} mutated inputs in {time.monotonic() - start:.0f} s; "
        f"{summary['clean_reruns']} clean reruns, differing: "
        f"{', '.join(summary['clean_rerun_differences']) or 'none'}"
    )
    print(f"\n{said}")
    if args.record:
        from benchmarks.results_tables import write_result

        counts = summary["by_base"]
        totals = Counter()
        for found in counts.values():
            totals.update(found)
        rows = [[name, *(counts[name].get(c, 0) for c in OUTCOMES)] for name in sorted(counts)]
        rows.append(["**all**", *(totals.get(c, 0) for c in OUTCOMES)])
        command = f"python -m tests.mutation_harness --count {args.count} --seed {args.seed}"
        path = write_result(
            "mutation", "Damaged inputs", command, ["input", *OUTCOMES], rows, said + "."
        )
        print(f"recorded in {path}")
    for failure in summary["failures"]:
        print(
            f"- {failure['outcome']}: {failure['base']} {failure['mutation']}\n{failure['detail']}"
        )


if __name__ == "__main__":
    main()
