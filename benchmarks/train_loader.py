"""Training-loader throughput: fierce_train.data.datasets.SampleStream over the sample shards,
against the floor of the same decoded samples held in memory, and against LeRobotDataset
reading the same episodes exported with ``fierce export lerobot``.

    python benchmarks/train_loader.py [--workers 2] [--batch-size 32] [--epochs 3]

Everything runs on the bundled sample (``fierce demo`` into a temporary directory):

* ``fierce`` - ``SampleStream(samples, "train", sample_kinds="window", shuffle=True)`` through a
  DataLoader with ``--workers`` workers and ``collate``: JPEG decode, resize, targets, masks.
  At 64 px (the default frame size) and at 128 px (the stored size: no resize, the size
  LeRobot decodes).
* ``floor`` - the same samples decoded once into tensors (frames, future frame, chunk and its
  mask, targets, masks), then ``TensorDataset`` + ``DataLoader(shuffle=True)`` in the main
  process: batching and copying alone.
* ``lerobot`` - ``LeRobotDataset`` (lerobot 0.6, offline, PyAV video backend) of the train
  episodes exported by ``export_lerobot``, with ``delta_timestamps`` asking for what a window
  sample holds: the three frames t-4, t-2, t of the camera and the next H commands, through a
  DataLoader with the same workers and batch size. Its items are every frame of every
  episode (LeRobot has no notion of decision steps), so only rates are compared.

The main process runs torch with one intra-op thread (``--threads``), as DataLoader workers
do: on a small or shared machine torch's thread pool makes the in-memory floor's batching
(and a loader without workers) many times slower, which would flatter the other rows.

Rates are samples per second over whole epochs, each epoch timed from creating the loader's
iterator (worker start-up included) to its last batch; the first epoch is reported apart from
the mean of the others.

``batched`` - the same stream with ``batch_size`` (it yields collated batches gathered from
its column-wise decoded row groups) through a DataLoader with ``batch_size=None``.

``cached`` - ``batched`` reading decoded frames from the frame cache (``fierce train cache``,
built at both sizes first, its build time printed); the other fierce rows are told not to.

Profile (cProfile of one SampleStream epoch in one process, 740 window samples of the demo
corpus at 64 px, 2026-12-17), before the column-wise decoding: JPEG decode ~30 % (2 941
decodes, four per sample, though consecutive windows of an execution share three of their
frames), building each sample's ~40 small tensors one sample at a time ~60 %, reading and
slicing the row group ~10 %. Acted on (``SampleDecoder.block``): each distinct frame of a row
group decoded once (782 decodes an epoch), every other field one array per row group, a
sample views of them: in one process 3.6x (5.0x batched). Then, measured with a dummy
dataset: torch shares every tensor a DataLoader worker sends through a shared-memory segment
and a file descriptor of its own, ~0.5 ms each on this machine, and a batch holds ~40 (29 ms
a batch against 6 ms for its two frame tensors alone); collate's ``Batch`` now crosses as one
tensor per dtype: 2 workers 614 -> 930 samples/s at 64 px. What is left: with 2 workers an
epoch takes ~0.8 s against ~0.5 s in one process; each worker of a shuffled row group
decodes ~92 % of its frames (703 and 682 of 758 here: a shuffled row group is cut into random
halves and every frame is in about four windows), but an unshuffled stream (contiguous
halves) was only ~8 % faster, so that is not the main cost; float32 frames (4x the bytes of
uint8) still cross, and on 2 cores the main process competes with both workers.

Then (2026-12-18) the decoded-frame cache: in one process an epoch at 64 px fell from
~0.19 s to ~0.08 s (JPEG decode was ~40 % of it, the frames' transpose another ~7 %). Three
runs (rates of later epochs; this machine ran the floor 2-3x faster than on 2026-12-17):
one process 5 181-5 579 samples/s against 2 854-3 022 batched without the cache (1.8x), 0.18-0.27
of the floor; 2 workers 1 507-1 668 against 1 188-1 466 (64 px), 624-764 against 597-662 (128
px): 0.06-0.09 of the floor. With 2 workers on 2 cores the loader is slower than one process:
an epoch spends ~0.1 s starting the workers (~0.05 s with ``persistent_workers``) and then
~10 ms a batch against ~3 ms in one process - each 6 MB batch copied into a shared-memory
segment by a worker and received by a main process that shares the two cores with them.
Sending the frames as uint8 and converting in the main process was measured slower (the
conversion moved, not removed). The goal of 0.5 is not reached with workers on this machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader, TensorDataset

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.demo import run_demo  # noqa: E402
from fierce_data.export.lerobot import export_lerobot  # noqa: E402
from fierce_train.data.batching import collate  # noqa: E402
from fierce_train.data.datasets import SampleStream  # noqa: E402
from fierce_train.data.frame_cache import build_frame_cache  # noqa: E402

LOADERS = (("fierce", False, False), ("batched", True, False), ("cached", True, True))
FLOOR_KEYS = (
    "frames",
    "future_frame",
    "chunk",
    "chunk_valid",
    "remaining",
    "progress_target",
    "failure_target",
    "failure_weight",
    "masks",
)


def epochs(make_iterator, count: int) -> tuple[list[float], int]:
    """Seconds of each epoch and the samples of one."""
    times, samples = [], 0
    for epoch in range(count):
        start = time.perf_counter()
        n = 0
        for batch in make_iterator(epoch):
            n += batch
        times.append(time.perf_counter() - start)
        samples = n
    return times, samples


def fierce_loader(
    samples: Path, frame_size: int, workers: int, batch_size: int, batched: bool, cached=False
):
    stream = SampleStream(
        samples,
        "train",
        sample_kinds="window",
        frame_size=frame_size,
        shuffle=True,
        seed=0,
        batch_size=batch_size if batched else None,
        frame_cache=cached,
    )
    if batched:  # the stream collates its batches itself
        loader = DataLoader(stream, batch_size=None, num_workers=workers)
    else:
        loader = DataLoader(stream, batch_size=batch_size, num_workers=workers, collate_fn=collate)

    def run(epoch: int):
        stream.set_epoch(epoch)
        for batch in loader:
            yield batch["frames"].shape[0]

    return run


def floor_loader(samples: Path, frame_size: int, batch_size: int):
    items = list(SampleStream(samples, "train", sample_kinds="window", frame_size=frame_size))
    tensors = [torch.stack([item[key] for item in items]) for key in FLOOR_KEYS]
    loader = DataLoader(TensorDataset(*tensors), batch_size=batch_size, shuffle=True)

    def run(epoch: int):
        torch.manual_seed(epoch)
        for batch in loader:
            yield batch[0].shape[0]

    return run


def lerobot_loader(dataset: Path, out: Path, workers: int, batch_size: int, horizon: int):
    os.environ["HF_HUB_OFFLINE"] = "1"
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    export_lerobot(dataset, out)  # the train split
    fps = LeRobotDataset("fierce/metaworld_peg_insert_side", root=out).fps
    camera = "observation.images.corner"
    data = LeRobotDataset(
        "fierce/metaworld_peg_insert_side",
        root=out,
        delta_timestamps={
            camera: [-4 / fps, -2 / fps, 0.0],
            "action": [k / fps for k in range(horizon)],
        },
        video_backend="pyav",
    )
    loader = DataLoader(data, batch_size=batch_size, num_workers=workers, shuffle=True)
    first = data[0]

    def run(epoch: int):
        torch.manual_seed(epoch)
        for batch in loader:
            yield batch[camera].shape[0]

    return run, tuple(first[camera].shape), tuple(first["action"].shape)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--lerobot-epochs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of this process")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        demo = run_demo(Path(tmp))
        print(f"demo restored and labelled in {time.perf_counter() - start:.1f} s")
        horizon = SampleStream(demo.samples, "train", sample_kinds="window").chunk_shape[0]
        rows = []  # (loader, frame size, workers, first epoch s, others s, samples)

        def measure(name, size, workers, run, count):
            times, n = epochs(run, count)
            rest = statistics.mean(times[1:]) if len(times) > 1 else times[0]
            rows.append((name, size, workers, times[0], rest, n))
            seconds = [round(t, 2) for t in times]
            print(f"  {name} {size}px x{workers}: {n} samples, epochs {seconds} s")

        w, b = args.workers, args.batch_size
        for size in (64, 128):
            start = time.perf_counter()
            build_frame_cache(demo.samples, size)
            print(f"  frame cache of {size}px built in {time.perf_counter() - start:.2f} s")
        for size in (64, 128):
            for name, batched, cached in LOADERS:
                run = fierce_loader(demo.samples, size, w, b, batched, cached)
                measure(name, size, w, run, args.epochs)
            measure("floor", size, 0, floor_loader(demo.samples, size, b), args.epochs)
        for name, batched, cached in LOADERS:
            run = fierce_loader(demo.samples, 64, 0, b, batched, cached)
            measure(name, 64, 0, run, args.epochs)
        start = time.perf_counter()
        run, image_shape, action_shape = lerobot_loader(
            demo.dataset, Path(tmp) / "lerobot", w, b, horizon
        )
        print(
            f"  lerobot export + load in {time.perf_counter() - start:.1f} s; items: "
            f"frames {image_shape}, actions {action_shape}"
        )
        measure("lerobot", image_shape[-1], w, run, args.lerobot_epochs)

    rate = {(r[0], r[1], r[2]): r[5] / r[4] for r in rows}
    print()
    print(f"batch size {b}; torch threads {torch.get_num_threads()}; CPUs {os.cpu_count()}")
    print(f"{'loader':<8} {'frames':>6} {'workers':>7} {'samples':>7} {'1st epoch/s':>11} "
          f"{'later/s':>8}")  # fmt: skip
    for name, size, workers, first, rest, n in rows:
        print(f"{name:<8} {size:>4}px {workers:>7} {n:>7} {n / first:>11.0f} {n / rest:>8.0f}")
    print()
    for name, _, _ in LOADERS:
        for size in (64, 128):
            ratio = rate[(name, size, w)] / rate[("floor", size, 0)]
            print(f"{name} / floor at {size}px ({w} workers): {ratio:.2f}")
    lerobot = next(v for k, v in rate.items() if k[0] == "lerobot")
    print(f"fierce / lerobot at 128px ({w} workers): {rate[('fierce', 128, w)] / lerobot:.2f}")
    print(
        f"fierce / lerobot at 64px vs 128px ({w} workers): {rate[('fierce', 64, w)] / lerobot:.2f}"
    )


if __name__ == "__main__":
    main()
