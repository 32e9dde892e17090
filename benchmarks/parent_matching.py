"""Parent matching on ground truth: accuracy, confidences, and speed.

    python benchmarks/parent_matching.py [--cases sample,bridge] [--workers N]

The bundled MetaWorld sample (30 parents, 128 px) and the Bridge fixture (25 parents, 64 px,
four views) are restored into a temporary directory; every parent's camera frames become a
corpus video the way an RBM-1M corpus publishes them (centre crop, resize, re-timed to the
corpus fps or uniformly subsampled, H.264 at CRF 23) and are matched back through the
Robometer reader against an index of all parents. Reported per variant: parent accuracy
(accepted and right), the fraction of frames mapped to exactly the step they show, the mean
|step error|, the confidence of the true parent and of the best other parent, how many
accepted records carry the variant's mark (a rewound video's non-monotone alignment, a
mirrored one's flag, an instruction ``mismatch``), and the same with the true parent left
out of the index (all must be rejected). The variants are the corpus's re-timings,
subsamplings, crops (to 70 %) and resizes, and the defects a corpus has: videos played
forward then back, labelled with another parent's instruction (the sample has one task, so
there a foreign one), and mirrored. Speed: trajectories per
second of matching (decode + fingerprint + search + alignment; ``--workers`` processes)
against the floor of decoding the same videos in one process and nothing else, in the same
run; and the index build time.

Profile (cProfile over every variant of both cases, the same decoded frames, 2026-12-18):
of 77 s, the query fingerprint ~38 % (the DCT hashes ``fingerprint.dct_hashes`` ~26 %: 99 windows
x 24 probe frames x 2 regions per video; the warps ~14 %), the fine search and coarse
pre-scores ~35 % (their region bit counts ~10 %), the alignment ~17 %. Acted on: one
alignment program for all shortlisted parents (``alignment.align_many``), bit counts summed
as integers, the hash median by sort: 72.6 s -> 59.7 s, records identical. Not taken: the
DCT as one matrix product per batch (28 % faster on large batches) rounds differently
(~1e-12), which could flip a bit at a median tie. What would reach half the rate of decoding
changes the records: fewer search windows or probe frames.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG  # noqa: E402
from fierce_data.ingest.robometer import open_robometer  # noqa: E402
from fierce_data.match.corpus import match_corpus
from fierce_data.match.index import ParentIndex
from fierce_data.match.matcher import match_frames
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402
from tests.robometer_corpus import (  # noqa: E402
    Variant,
    ground_truth_corpus,
    match_accuracy,
    parent_videos,
)

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = ROOT / "tests" / "fixtures" / "rlds" / "bridge_dataset" / "1.0.0"
BRIDGE_CONFIG = ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"

CASES = {
    # name: (dataset, view, parent Hz, source, variants)
    "sample": (
        "sample",
        "corner",
        10.0,
        "metaworld_peg_insert_side",
        [
            Variant("retimed-15fps-crop90", 15.0, "retime", 0.90),
            Variant("retimed-30fps-crop95", 30.0, "retime", 0.95),
            Variant("subsampled-32-crop88-112px", 10.0, 32, 0.88, (112, 112)),
            Variant("subsampled-16-crop92-96px", 8.0, 16, 0.92, (96, 96)),
            Variant("rewound-15fps-crop90", 15.0, "retime", 0.90, rewound=True),
            Variant("other-instruction-15fps", 15.0, "retime", 0.90, wrong_task=True),
            Variant("retimed-15fps-crop70", 15.0, "retime", 0.70),
            Variant("mirrored-15fps-crop90", 15.0, "retime", 0.90, mirrored=True),
        ],
    ),
    "bridge": (
        "bridge",
        "image_0",
        5.0,
        "bridge",
        [
            Variant("retimed-15fps-crop90", 15.0, "retime", 0.90),
            Variant("subsampled-8-crop92", 5.0, 8, 0.92),
            Variant("rewound-15fps-crop90", 15.0, "retime", 0.90, rewound=True),
            Variant("other-instruction-15fps", 15.0, "retime", 0.90, wrong_task=True),
            Variant("retimed-15fps-crop70", 15.0, "retime", 0.70),
            Variant("mirrored-15fps-crop90", 15.0, "retime", 0.90, mirrored=True),
        ],
    ),
}


# what an accepted record of a variant must say of it (the "marked" column)
MARKS = {
    "rewound": lambda r: not r.monotone,
    "mirrored": lambda r: r.mirrored,
    "wrong_task": lambda r: r.task_match == "mismatch",
}


def _kind(variant: Variant) -> str | None:
    return next((k for k in MARKS if getattr(variant, k)), None)


def quantiles(values) -> str:
    if not values:
        return "-"
    q = np.quantile(np.asarray(values, float), [0.0, 0.5, 1.0])
    return f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="sample,bridge")
    parser.add_argument("--workers", type=int, default=1, help="processes matching")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        datasets = {}
        if "sample" in args.cases:
            datasets["sample"] = tmp / "sample"
            restore([SAMPLE], load_config(SAMPLE_CONFIG), datasets["sample"], workers=1)
        if "bridge" in args.cases:
            datasets["bridge"] = tmp / "bridge"
            restore([BRIDGE], load_config(BRIDGE_CONFIG), datasets["bridge"], workers=1)
        print(
            "| corpus | variant | videos | parent accuracy | exact frames | mean step error "
            "| confidence true (min/med/max) | best other (min/med/max) | marked "
            "| rejected w/o parent | match traj/s | decode-only traj/s | ratio |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for case in args.cases.split(","):
            dataset_name, view, hz, source, variants = CASES[case]
            dataset = datasets[dataset_name]
            start = time.perf_counter()
            index = ParentIndex.build([dataset])
            build = time.perf_counter() - start
            frames = len(index.steps)
            print(f"<!-- {case}: index of {frames} parent frames in {build:.1f} s -->")
            parents = [v for _, v in sorted(parent_videos(dataset, view).items())]
            # each variant alone, then all of them in one corpus (worker start-up amortized)
            for chosen in [[v] for v in variants] + [variants]:
                name = chosen[0].name if len(chosen) == 1 else f"all {len(chosen)} in one corpus"
                root, truth = ground_truth_corpus(
                    tmp / case / name.replace(" ", "-"), parents, chosen, hz, "corpus"
                )
                corpus = open_robometer(root)
                start = time.perf_counter()
                decoded = [corpus.frames(t) for t in corpus.trajectories]
                decode = time.perf_counter() - start
                start = time.perf_counter()
                records, _ = match_corpus(corpus, index, {"corpus": source}, workers=args.workers)
                match = time.perf_counter() - start
                accuracy = match_accuracy(records, truth)
                rejected = 0
                pairs = zip(corpus.trajectories, decoded, strict=True) if len(chosen) == 1 else ()
                for trajectory, (video, times) in pairs:
                    alone = match_frames(
                        trajectory.id,
                        video,
                        times,
                        index.drop([truth[trajectory.id][0]]),
                        data_source="corpus",
                        task=trajectory.task,
                        source_map={"corpus": source},
                    )
                    rejected += not alone.accepted
                n = len(records)
                marked = "-"
                if len(chosen) == 1 and (mark := MARKS.get(_kind(chosen[0]))):
                    hits = sum(r.accepted and mark(r) for r in records)
                    marked = f"{hits}/{sum(r.accepted for r in records)}"
                rejections = f"{rejected}/{n}" if len(chosen) == 1 else "-"
                print(
                    f"| {case} | {name} | {n} | {accuracy['parent_accuracy']:.3f} "
                    f"| {accuracy['frame_exact']:.3f} | {accuracy['mean_step_error']:.3f} "
                    f"| {quantiles([r.confidence for r in records])} "
                    f"| {quantiles([r.runner_up_confidence or 0 for r in records])} "
                    f"| {marked} | {rejections} | {n / match:.1f} | {n / decode:.1f} "
                    f"| {decode / match:.2f} |"
                )


if __name__ == "__main__":
    main()
