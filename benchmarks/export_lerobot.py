"""LeRobot export throughput: fierce's export against lerobot's own add_frame / save_episode
path on the same episodes, and against the floor of encoding the same frames with the same
codec settings and nothing else.

    python benchmarks/export_lerobot.py [--episodes 30] [--repeats 2] [--size 320x240]

The episodes are the bundled sample restored into a temporary dataset (128x128 JPEG frames;
``--size WxH`` re-encodes them at that size first, to compare with figures taken at 320x240).
``lerobot`` is ``export_lerobot(writer="lerobot-png")``: lerobot's default add_frame /
save_episode writer, which saves every frame as a PNG and encodes each episode from them.
``streaming`` is lerobot's writer with its streaming encoder. ``fierce`` is ``fierce export
lerobot`` (the direct writer). ``floor`` encodes the decoded frames of every episode with PyAV
and lerobot's default settings (libsvtav1, yuv420p, g=2, crf=30) and writes nothing else.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG  # noqa: E402
from fierce_data.export.lerobot import export_lerobot  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402


def decoded_episodes(dataset: Path) -> list[list[np.ndarray]]:
    episodes: dict[str, list[np.ndarray]] = {}
    for shard in sorted(dataset.glob("*/steps-*.parquet")):
        table = pq.read_table(shard, columns=["parent_id", "camera_corner"]).to_pylist()
        for row in table:
            if row["camera_corner"] is not None:
                image = cv2.imdecode(np.frombuffer(row["camera_corner"], np.uint8), 1)
                episodes.setdefault(row["parent_id"], []).append(
                    cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
                )
    return list(episodes.values())


def resize_frames(dataset: Path, width: int, height: int) -> None:
    """Rewrite the shards' camera frames at width x height (JPEG, quality 90)."""
    for shard in sorted(dataset.glob("*/steps-*.parquet")):
        table = pq.read_table(shard)
        frames = []
        for frame in table.column("camera_corner").to_pylist():
            if frame is None:
                frames.append(None)
                continue
            image = cv2.imdecode(np.frombuffer(frame, np.uint8), 1)
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
            frames.append(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
        index = table.schema.get_field_index("camera_corner")
        table = table.set_column(index, "camera_corner", pa.array(frames, pa.binary()))
        pq.write_table(table, shard)


def encode_floor(episodes: list[list[np.ndarray]], out: Path) -> int:
    frames = 0
    for n, episode in enumerate(episodes):
        with av.open(str(out / f"{n}.mp4"), "w") as container:
            stream = container.add_stream("libsvtav1", rate=10)
            stream.width, stream.height = episode[0].shape[1], episode[0].shape[0]
            stream.pix_fmt = "yuv420p"
            stream.options = {"g": "2", "crf": "30"}
            for image in episode:
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
                frames += 1
            container.mux(stream.encode(None))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--size", help="re-encode the frames at WxH first, e.g. 320x240")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="fierce-export-") as tmp:
        work = Path(tmp)
        logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[: args.episodes]
        restore(logs, load_config(SAMPLE_CONFIG), work / "dataset")
        if args.size:
            width, height = (int(v) for v in args.size.lower().split("x"))
            resize_frames(work / "dataset", width, height)
        episodes = decoded_episodes(work / "dataset")
        times: dict[str, list[float]] = {"lerobot": [], "streaming": [], "fierce": [], "floor": []}
        frames = {}
        export_lerobot(work / "dataset", work / "warm-up", splits=None)  # imports lerobot, codecs
        for repeat in range(args.repeats):
            for name, writer in (
                ("lerobot", "lerobot-png"),
                ("streaming", "lerobot"),
                ("fierce", "direct"),
            ):
                out = work / f"{name}-{repeat}"
                start = time.perf_counter()
                frames[name] = export_lerobot(
                    work / "dataset", out, writer=writer, splits=None
                ).frames
                times[name].append(time.perf_counter() - start)
                shutil.rmtree(out)
            floor_dir = work / f"floor-{repeat}"
            floor_dir.mkdir()
            start = time.perf_counter()
            frames["floor"] = encode_floor(episodes, floor_dir)
            times["floor"].append(time.perf_counter() - start)
        height, width = episodes[0][0].shape[:2]
        print(f"{len(episodes)} episodes, {width}x{height} frames; median of {args.repeats}")
        rate = {}
        for name in ("lerobot", "streaming", "fierce", "floor"):
            t = statistics.median(times[name])
            rate[name] = frames[name] / t
            print(f"{name:8s} {t:6.2f} s  {frames[name]:5d} frames  {rate[name]:7.1f} frames/s")
        print(
            f"fierce / lerobot: {rate['fierce'] / rate['lerobot']:.2f}x; "
            f"fierce / encoder floor: {rate['fierce'] / rate['floor']:.2f}"
        )


if __name__ == "__main__":
    main()
