"""RLDS reader throughput against a plain sequential read of the same bytes (the I/O floor).

    python benchmarks/rlds_read.py [--copies 40] [--repeats 5]

Builds a TFDS directory whose train shard is the Bridge fixture's records repeated ``copies``
times (TFRecord records are self-delimiting, so the bytes concatenate into a valid shard), then
alternates, in one run: reading the shard in 4 MiB blocks and doing nothing else, and
``RldsDataset.episodes`` (both CRC32C checks, tf.train.Example decoding, steps rebuilt as
arrays; images stay encoded). Reports episodes/s and MB/s and the ratio reader / floor.

Profile (cProfile, 250 episodes, 2026-12-17): the pure-Python protobuf reader took ~75 % of
the reader (``_fields`` / ``_varint`` walking every field), so tf.train.Example now goes
through protobuf's upb runtime (``fierce_data.ingest.tf_example``): 1.06 s -> 0.15 s profiled.
What is left per episode is upb's lazy creation of Python wrappers for the 20 features and
the per-leaf reshaping (about 0.3 ms an episode against a floor that copies the episode's
140 kB from the page cache in about 0.03 ms): the floor is a memory copy, so a ratio near
0.5 would need the episode's arrays built without Python objects per feature.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.ingest.rlds import RldsDataset, RldsEpisode  # noqa: E402

BRIDGE = ROOT / "tests" / "fixtures" / "rlds" / "bridge_dataset" / "1.0.0"
SHARD = "bridge_dataset-train.tfrecord-00000-of-00001"


def build(directory: Path, copies: int) -> Path:
    directory.mkdir(parents=True)
    shutil.copy(BRIDGE / "features.json", directory)
    info = json.loads((BRIDGE / "dataset_info.json").read_text())
    train = next(s for s in info["splits"] if s["name"] == "train")
    train["shardLengths"] = [str(int(train["shardLengths"][0]) * copies)]
    info["splits"] = [train]
    (directory / "dataset_info.json").write_text(json.dumps(info))
    data = (BRIDGE / SHARD).read_bytes()
    with (directory / SHARD).open("wb") as handle:
        for _ in range(copies):
            handle.write(data)
    return directory / SHARD


def floor(path: Path) -> int:
    total = 0
    with path.open("rb") as handle:
        while block := handle.read(4 << 20):
            total += len(block)
    return total


def reader(directory: Path) -> int:
    count = 0
    for episode in RldsDataset(directory).episodes("train"):
        assert isinstance(episode, RldsEpisode), episode
        count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--copies", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="fierce-rlds-") as tmp:
        shard = build(Path(tmp) / "bridge", args.copies)
        megabytes = shard.stat().st_size / 1e6
        floor(shard)  # warm the page cache for both
        times: dict[str, list[float]] = {"floor": [], "reader": []}
        episodes = 0
        for _ in range(args.repeats):
            start = time.perf_counter()
            floor(shard)
            times["floor"].append(time.perf_counter() - start)
            start = time.perf_counter()
            episodes = reader(shard.parent)
            times["reader"].append(time.perf_counter() - start)
        print(
            f"{episodes} episodes, {megabytes:.1f} MB; {args.repeats} alternating repeats, medians"
        )
        for name in ("floor", "reader"):
            t = statistics.median(times[name])
            print(f"{name:7s} {t:.3f} s  {episodes / t:9.0f} episodes/s  {megabytes / t:8.1f} MB/s")
        ratio = statistics.median(
            f / r for f, r in zip(times["floor"], times["reader"], strict=True)
        )
        print(f"ratio reader/floor throughput: {ratio:.3f}")


if __name__ == "__main__":
    main()
