"""Engines side by side: restore and parent-matching throughput with the local engine at 1 and
2 workers and with Ray on 2 CPUs, as ratios against one local process measured in the same run.

    python benchmarks/scale.py [--repeats 3] [--logs 50]

Restore: the bundled sample's logs (``--logs``) into a fresh dataset per run (nothing is
skipped). Matching: one corpus video per parent of the restored sample (re-timed to 15 fps,
cropped to 90 %, H.264), matched against the index of every parent. The engines alternate
within each repeat; the table gives the median wall time and its ratio to one local process.
Ray starts once (its start-up, a few seconds, is not timed: a cluster is started once for many
runs) with ``num_cpus=2``. Part (b) of issue 15 — a sharded on-disk parent index and its peak
RSS at 10 M frames — is not built yet.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG  # noqa: E402
from fierce_data.engine.local import LocalEngine  # noqa: E402
from fierce_data.engine.ray import RayEngine  # noqa: E402
from fierce_data.ingest.robometer import open_robometer  # noqa: E402
from fierce_data.match.index import ParentIndex  # noqa: E402
from fierce_data.match.matcher import match_corpus  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402
from tests.robometer_corpus import Variant, ground_truth_corpus, parent_videos  # noqa: E402

SOURCE = "metaworld_peg_insert_side"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--logs", type=int, default=50)
    args = parser.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # None: the stages' own one-process path (restore's LocalEngine(1), matching in-process)
    engines = {"local, 1 worker": None, "local, 2 workers": LocalEngine(2)}
    engines["ray, 2 CPUs"] = RayEngine()
    config = load_config(SAMPLE_CONFIG)
    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[: args.logs]
    times: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dataset = tmp / "dataset"
        restore(logs, config, dataset)
        parents = [v for _, v in sorted(parent_videos(dataset, "corner").items())]
        variant = Variant("retimed-15fps-crop90", 15.0, "retime", 0.90)
        root, _ = ground_truth_corpus(tmp / "corpus", parents, [variant], 10.0, "corpus")
        index = ParentIndex.build([dataset])
        for repeat in range(args.repeats):
            for name, engine in engines.items():
                out = tmp / f"restore-{repeat}"
                start = time.perf_counter()
                restore(logs, config, out, engine=engine)
                times.setdefault(("restore", name), []).append(time.perf_counter() - start)
                shutil.rmtree(out)
                start = time.perf_counter()
                match_corpus(open_robometer(root), index, {"corpus": SOURCE}, engine=engine)
                times.setdefault(("matching", name), []).append(time.perf_counter() - start)
    ray.shutdown()
    print(f"{len(logs)} logs, {len(parents)} corpus videos, {args.repeats} repeats (median s)\n")
    print("| stage | engine | median s | throughput vs 1 local worker |")
    print("|---|---|---|---|")
    for stage, items in (("restore", "logs"), ("matching", "videos")):
        base = statistics.median(times[(stage, "local, 1 worker")])
        for name in engines:
            median = statistics.median(times[(stage, name)])
            print(f"| {stage} ({items}) | {name} | {median:.2f} | {base / median:.2f} |")


if __name__ == "__main__":
    main()
