"""Scale: (a) the engines side by side, (b) matching against a parent index of 10 M frames.

    python benchmarks/scale.py [--parts a,b] [--repeats 3] [--logs 50] [--frames 10000000]
                               [--videos 1000] [--workdir DIR] [--record]

(a) Restore and parent-matching throughput with the local engine at 1 and 2 workers, with
Ray's own local instance of 2 CPUs, and with an external cluster of two nodes of 1 CPU each
(a head and a worker node started by ``ray start`` in processes of their own, each in its own
working directory: ``tests/ray_cluster.py``) joined by its address, as ratios against one
local process measured in the same run. Restore: the bundled sample's logs (``--logs``, by
their paths relative to the project's root) into a fresh dataset per run (nothing is
skipped). Matching: one corpus video per parent of the restored sample (re-timed to 15 fps,
cropped to 90 %, H.264), matched against the index of every parent. Two rounds, one per Ray:
the local engine and Ray's local instance, then one local process and the cluster; the engines
alternate within each repeat, and one local process is measured in both rounds. The table
gives the median wall time and its ratio to one local process. Each Ray is started and joined
once per round (its start-up, a few seconds, and a first trivial task are not timed: a
cluster is started once for many runs), and stopped after it; the cluster's nodes are killed
by their process ids. ``--record`` writes the table to ``docs/results/scale_engines.json``
(rendered into docs/results.md by ``benchmarks/results_tables.py``).

(b) A synthetic on-disk parent index (:class:`~fierce_data.match.disk_index.DiskParentIndex`)
of ``--frames`` parent frames: task k of source "synthetic" holds the bundled sample's 50
parents (their real fingerprints, about 32 hashed frames each), parent k mod 50 exactly and
the 49 others with about 8 of every hash's 64 bits flipped, so a partition is one task of 50
parents (1 577 frames) and 10 M frames are 6 342 tasks. ``--videos`` queries (the 50 corpus
videos of part (a), video i given task k_i spread over all tasks, so its true parent is in
its partition) are decoded and matched one at a time in a fresh process, once against the
disk index and once against the same fingerprints loaded into an in-memory
:class:`~fierce_data.match.index.ParentIndex`: the peak RSS of each process, seconds per video
(decoding included) and the share matched to the true parent. The index is written under
``--workdir`` (2.2 GB at 10 M frames) and reused by a rerun.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG  # noqa: E402
from fierce_data.engine.local import LocalEngine  # noqa: E402
from fierce_data.engine.ray import RayEngine  # noqa: E402
from fierce_data.ingest.robometer import open_robometer  # noqa: E402
from fierce_data.match.corpus import match_corpus  # noqa: E402
from fierce_data.match.disk_index import DiskParentIndex  # noqa: E402
from fierce_data.match.index import ParentIndex  # noqa: E402
from fierce_data.match.matcher import match_frames  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402
from tests.robometer_corpus import Variant, ground_truth_corpus, parent_videos  # noqa: E402

SOURCE = "metaworld_peg_insert_side"
SYNTHETIC = "synthetic"


LOCAL = "local, 1 worker"


def engines_part(args, dataset: Path, corpus: Path, logs: list[Path]) -> None:
    """Part (a)."""
    import ray

    from tests.ray_cluster import RayNodes

    config = load_config(SAMPLE_CONFIG)
    index = ParentIndex.build([dataset])
    times: dict[tuple[str, str], list[float]] = {}
    # None: the stages' own one-process path (restore's LocalEngine(1), matching in-process)
    engines = {LOCAL: None, "local, 2 workers": LocalEngine(2)}
    engines["ray, a local instance of 2 CPUs"] = RayEngine(num_cpus=2)
    time_engines(args.repeats, engines, logs, config, corpus, index, times)
    ray.shutdown()
    names = list(engines)
    with RayNodes() as nodes:
        address = nodes.start_head(cpus=1)
        nodes.add_node(cpus=1)
        engines = {LOCAL: None, "ray, a cluster of 2 nodes of 1 CPU": RayEngine(address)}
        time_engines(args.repeats, engines, logs, config, corpus, index, times)
        ray.shutdown()
    names += list(engines)[1:]
    videos = len(open_robometer(corpus).trajectories)
    print(f"(a) {len(logs)} logs, {videos} corpus videos, {args.repeats} repeats (median s)\n")
    columns = ["stage", "engine", "median s", "throughput vs 1 local worker"]
    rows = []
    for stage, items in (("restore", "logs"), ("matching", "videos")):
        base = statistics.median(times[(stage, LOCAL)])
        for name in names:
            median = statistics.median(times[(stage, name)])
            rows.append([f"{stage} ({items})", name, f"{median:.2f}", f"{base / median:.2f}"])
    print("| " + " | ".join(columns) + " |\n" + "|---" * len(columns) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    if args.record:
        from benchmarks.results_tables import write_result

        command = f"benchmarks/scale.py --parts a --repeats {args.repeats} --logs {args.logs}"
        title = "Restore and matching throughput per engine"
        notes = (
            f"{len(logs)} logs and {videos} corpus videos; one local process measured in both "
            "rounds (with the local Ray, then with the cluster), its median over both; the "
            "cluster's two nodes run on this machine."
        )
        print(write_result("scale_engines", title, command, columns, rows, notes))


def time_engines(repeats, engines, logs, config, corpus, index, times) -> None:
    """``repeats`` rounds of restoring ``logs`` and matching ``corpus`` on each engine in
    turn, their wall times appended to ``times[(stage, engine name)]``. A Ray engine first
    connects and runs one trivial task, not timed."""
    for engine in engines.values():
        if isinstance(engine, RayEngine):
            list(engine.map_unordered(abs, [0]))
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(repeats):
            for name, engine in engines.items():
                out = Path(tmp) / f"restore-{repeat}"
                start = time.perf_counter()
                restore(logs, config, out, engine=engine)
                times.setdefault(("restore", name), []).append(time.perf_counter() - start)
                shutil.rmtree(out)
                start = time.perf_counter()
                match_corpus(open_robometer(corpus), index, {"corpus": SOURCE}, engine=engine)
                times.setdefault(("matching", name), []).append(time.perf_counter() - start)


def synthetic_index(root: Path, sample: ParentIndex, frames: int) -> DiskParentIndex:
    """Tasks of the sample's parents, one exact and the others bit-flipped, until ``frames``
    frames are written (reused when ``root`` holds one of that size)."""
    if (root / "manifest.json").exists():
        index = DiskParentIndex(root)
        if index.frames >= frames:
            return index
        shutil.rmtree(root)
    per_task = sample.hashes.shape[-1]
    tasks = -(-frames // per_task)
    rng = np.random.default_rng(0)
    top = np.iinfo(np.uint64).max

    def views():
        for k in range(tasks):
            for j, entry in enumerate(sample.entries):
                hashes, steps, times = sample.entry_arrays(entry)
                if j != k % len(sample.entries):  # about 8 of 64 bits flipped
                    bits = [rng.integers(0, top, hashes.shape, np.uint64, True) for _ in range(3)]
                    hashes = hashes ^ (bits[0] & bits[1] & bits[2])
                named = replace(
                    entry,
                    parent_id=f"t{k:05d}/{entry.parent_id}",
                    split="train",
                    source=SYNTHETIC,
                    task=f"synthetic task {k:05d}",
                )
                yield named, steps, times, hashes

    start = time.perf_counter()
    index = DiskParentIndex.write(root, views(), run_key="synthetic")
    print(
        f"(b) wrote {index.frames:,} frames in {len(index.partitions)} partitions "
        f"({time.perf_counter() - start:.0f} s)"
    )
    return index


def match_worker(index_root: str, corpus_root: str, pairs_path: str, videos: int, mode: str):
    """One process matching ``videos`` corpus videos (decoded, fingerprinted and matched one
    at a time) against the index, read from disk or loaded into memory first; prints a JSON
    line (seconds per video, peak RSS, share matched to the true parent)."""
    import json
    import resource

    pairs = json.loads(Path(pairs_path).read_text())  # [trajectory id, its parent], in order
    corpus = open_robometer(Path(corpus_root))
    trajectories = {t.id: t for t in corpus.trajectories}
    disk = DiskParentIndex(Path(index_root))
    index = disk
    if mode == "memory":
        entries, parts, offset = [], [], 0
        for entry in disk.entries_of(disk.sources):
            hashes, steps, times = disk.entry_arrays(entry)
            entries.append(replace(entry, offset=offset, partition=""))
            parts.append((np.array(steps), np.array(times), np.array(hashes)))
            offset += entry.length
        index = ParentIndex._of_parts(entries, parts, disk.crops)
        del parts, disk
    tasks = len(index.task_keys([SYNTHETIC]))
    correct, start = 0, time.perf_counter()
    for i in range(videos):
        k = i * tasks // videos
        trajectory_id, parent = pairs[k % len(pairs)]
        frames, times = corpus.frames(trajectories[trajectory_id])
        record = match_frames(
            f"video-{i}",
            frames,
            times,
            index,
            data_source="corpus",
            task=f"synthetic task {k:05d}",
            source_map={"corpus": SYNTHETIC},
        )
        correct += record.accepted and record.parent_id == f"t{k:05d}/{parent}"
    seconds = (time.perf_counter() - start) / videos
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    print(json.dumps({"seconds_per_video": seconds, "peak_rss": peak, "correct": correct / videos}))


def index_part(args, dataset: Path, corpus: Path, truth: dict, workdir: Path) -> None:
    """Part (b)."""
    import json
    import subprocess

    sample = ParentIndex.build([dataset])
    index = synthetic_index(workdir / "index", sample, args.frames)
    video_of = {parent: trajectory for trajectory, (parent, _) in truth.items()}
    pairs = [[video_of[e.parent_id], e.parent_id] for e in sample.entries]
    path = workdir / "videos.json"
    path.write_text(json.dumps(pairs))
    print(
        f"(b) {index.frames:,} parent frames, {len(index.partitions)} partitions "
        f"(one per task), {args.videos} videos\n"
    )
    print("| index | s per video (decode + match) | peak RSS | matched to the true parent |")
    print("|---|---|---|---|")
    results = {}
    for mode in ("disk", "memory"):
        command = [sys.executable, __file__, "--match-worker", str(index.root), str(corpus)]
        command += [str(path), str(args.videos), mode]
        output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        results[mode] = r = json.loads(output.strip().splitlines()[-1])
        print(
            f"| {mode} | {r['seconds_per_video']:.3f} | {r['peak_rss'] / 2**20:,.0f} MiB | "
            f"{r['correct']:.1%} |"
        )
    disk, memory = results["disk"], results["memory"]
    print(
        f"\ndisk / memory: {disk['seconds_per_video'] / memory['seconds_per_video']:.2f}x the "
        f"time per video, {disk['peak_rss'] / memory['peak_rss']:.2f}x the peak RSS"
    )
    minutes = disk["seconds_per_video"] * 1e6 / (100 * args.cores_per_node) / 60
    print(
        f"projection (not measured): 1 M videos on 100 nodes of {args.cores_per_node} cores, "
        "one video per core at this machine's speed against partitions of this size: "
        f"{minutes:.0f} min, if the cluster's storage serves the partitions as this disk does"
    )


def main() -> None:
    if sys.argv[1:2] == ["--match-worker"]:
        match_worker(*sys.argv[2:5], int(sys.argv[5]), sys.argv[6])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="a,b")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--logs", type=int, default=50)
    parser.add_argument("--frames", type=int, default=10_000_000)
    parser.add_argument("--videos", type=int, default=1000)
    parser.add_argument("--cores-per-node", type=int, default=16)
    parser.add_argument("--workdir", type=Path, default=None, help="where (b)'s index is kept")
    parser.add_argument("--record", action="store_true", help="write docs/results/scale_engines")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    args.workdir = args.workdir.absolute() if args.workdir else None
    root = Path(__file__).resolve().parents[1]
    os.chdir(root)  # the logs by relative paths, as a user in the project's root gives them
    logs = sorted(p.relative_to(root) for p in SAMPLE.iterdir() if p.is_dir())[: args.logs]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dataset = tmp / "dataset"
        restore(logs, load_config(SAMPLE_CONFIG), dataset)
        parents = [v for _, v in sorted(parent_videos(dataset, "corner").items())]
        variant = Variant("retimed-15fps-crop90", 15.0, "retime", 0.90)
        corpus, truth = ground_truth_corpus(tmp / "corpus", parents, [variant], 10.0, "corpus")
        if "a" in parts:
            engines_part(args, dataset, corpus, logs)
        if "b" in parts:
            workdir = args.workdir or tmp
            workdir.mkdir(parents=True, exist_ok=True)
            index_part(args, dataset, corpus, truth, workdir)


if __name__ == "__main__":
    main()
