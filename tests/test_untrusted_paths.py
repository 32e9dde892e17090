"""Paths that come from data stay inside their folder: a crafted sidecar template, RLDS
``dataset_info.json``, LeRobot ``meta/info.json``, Robometer metadata and a dataset's camera
names are each refused naming the file, the field and the path (exit 2 on the command line),
before anything outside is read or written."""

from __future__ import annotations

import json
import shutil

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from cli.main import app
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.export.lerobot import export_lerobot
from fierce_data.ingest.lerobot import LeRobotDatasetDir
from fierce_data.ingest.rlds import RldsDataset
from fierce_data.ingest.robometer import open_robometer
from fierce_data.paths import UnsafePathError, contained
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import ConfigError, load_config

from .conftest import BRIDGE, ROOT, config_with, episodes_of, quarantine_of, restamp
from .lerobot_dataset import LEROBOT_CONFIG, write_lerobot_dataset

BRIDGE_CONFIG = ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"
runner = CliRunner()


def _one_error_line(result, code: int) -> str:
    assert result.exit_code == code, result.output
    (line,) = result.output.strip().splitlines()
    assert line.startswith("error: ") and "outside" in line, line
    return line


def test_contained_resolves_dots_and_refuses_what_leaves(tmp_path):
    assert contained(tmp_path, "a/../b/c.mp4", source="f", field="k") == tmp_path / "b" / "c.mp4"
    for escape in ("../x", "a/../../x", "/etc/passwd", "a/\0b"):
        with pytest.raises(UnsafePathError, match=r"f: k names .* outside"):
            contained(tmp_path, escape, source="f", field="k")


@pytest.mark.parametrize("template", ["{stem:.>2.0}/{name}.yaml", "../{stem}.yaml", "/tmp/{stem}"])
def test_a_sidecar_template_is_checked_as_the_path_it_formats_to(template):
    """``{stem:.>2.0}`` cuts the name to nothing and pads it to '..': the text has no '..'."""
    with pytest.raises(ConfigError, match=r"outcome\.sidecar: .*formats to"):
        config_with({"outcome.sidecar": template})


def test_a_sidecar_template_with_an_unknown_field_is_refused():
    with pytest.raises(ConfigError, match=r"outcome\.sidecar: .*KeyError"):
        config_with({"outcome.sidecar": "{episode}.yaml"})


def test_a_log_whose_name_formats_its_sidecar_out_of_its_folder_is_quarantined(tmp_path):
    """A template that is fine for most names (``ll/log.outcome.yaml`` for ``log.bag``) but
    leaves the folder for ``.r.bag``: the verified success planted outside is not restored."""
    logs = tmp_path / "logs"
    inner = logs / "inner"
    inner.mkdir(parents=True)
    write_reaching_log(inner, ".r", "ros1", ReachingEpisode(seed=0, duration_s=1.5))
    planted = {"success": True, "verified": True, "termination": "success"}
    (logs / ".r.outcome.yaml").write_text(yaml.safe_dump(planted))
    config = config_with({"outcome.sidecar": "{stem[0]}{stem[0]}/{stem}.outcome.yaml"})
    out = tmp_path / "out"
    report = restore([inner], config, out)
    assert (report.episodes, report.quarantined) == (0, 1)
    (row,) = quarantine_of(out).to_dicts()
    assert row["stage"] == "outcome" and row["input_path"].endswith(".r.bag")
    assert "outcome.sidecar names '../.r.outcome.yaml'" in row["reason"]
    assert "outside" in row["reason"]


def _bridge_with(tmp_path, edit) -> RldsDataset:
    copy = tmp_path / "bridge"
    shutil.copytree(BRIDGE, copy)
    info = json.loads((copy / "dataset_info.json").read_text())
    edit(info)
    (copy / "dataset_info.json").write_text(json.dumps(info))
    return copy


def _set_template(template: str):
    def edit(info):
        for split in info["splits"]:
            split["filepathTemplate"] = template

    return edit


@pytest.mark.parametrize(
    "edit, field",
    [
        (_set_template("../../{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"), "filepathTemplate"),
        (_set_template("/tmp/{DATASET}-{SHARD_INDEX}"), "filepathTemplate"),
        (lambda info: info.update(name="../../../elsewhere"), "filepathTemplate"),
    ],
    ids=["template-up", "template-absolute", "dataset-name"],
)
def test_rlds_shard_paths_stay_in_the_dataset(tmp_path, edit, field):
    copy = _bridge_with(tmp_path, edit)
    with pytest.raises(UnsafePathError, match=rf"dataset_info\.json: splits\['\w+'\]\.{field}"):
        RldsDataset(copy)
    result = runner.invoke(
        app, ["restore", str(copy), "-c", str(BRIDGE_CONFIG), "-o", str(tmp_path / "out")]
    )
    assert field in _one_error_line(result, 2)


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory):
    return write_lerobot_dataset(tmp_path_factory.mktemp("lerobot") / "pushing")


@pytest.mark.parametrize(
    "key, template",
    [
        ("data_path", "../../data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
        ("video_path", "/tmp/{video_key}/file-{file_index:03d}.mp4"),
        ("video_path", "videos/{video_key:.>2.0}/../../x-{file_index}.mp4"),
    ],
)
def test_lerobot_file_templates_stay_in_the_dataset(lerobot_root, tmp_path, key, template):
    copy = tmp_path / "copy"
    shutil.copytree(lerobot_root, copy)
    info = json.loads((copy / "meta" / "info.json").read_text())
    info[key] = template
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(UnsafePathError, match=rf"meta/info\.json: {key} names .* outside"):
        LeRobotDatasetDir(copy)
    config = tmp_path / "lerobot.yaml"
    config.write_text(LEROBOT_CONFIG)
    result = runner.invoke(
        app, ["restore", str(copy), "-c", str(config), "-o", str(tmp_path / "o")]
    )
    assert key in _one_error_line(result, 2)


def test_robometer_video_paths_stay_in_the_corpus(tmp_path):
    outside = tmp_path / "outside.mp4"
    outside.write_bytes(b"not read: the path is refused first")
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "inside.mp4").write_bytes(b"")
    for video in (str(outside), "../outside.mp4"):
        table = pa.table({"id": ["a", "b"], "task": ["t", "t"], "file_name": ["inside.mp4", video]})
        pq.write_table(table, corpus / "metadata.parquet")
        with pytest.raises(UnsafePathError, match=r"metadata\.parquet: file_name names .* outside"):
            open_robometer(corpus)


def test_robometer_lerobot_templates_stay_in_the_corpus(lerobot_root, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(lerobot_root, copy)
    assert open_robometer(copy).trajectories  # the untouched copy reads
    info = json.loads((copy / "meta" / "info.json").read_text())
    info["video_path"] = "../{video_key}.mp4"
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(UnsafePathError, match=r"info\.json: video_path names .* outside"):
        open_robometer(copy)


def test_an_exports_video_folders_from_camera_names_stay_in_the_export(tmp_path):
    """A camera name read back from episodes.parquet becomes a folder of the export: one
    that climbs out of it is refused before anything is written (the copy is re-signed, so it
    passes verification)."""
    dataset = tmp_path / "dataset"
    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:2]
    restore(logs, load_config(SAMPLE_CONFIG), dataset)
    first, *others = episodes_of(dataset)["camera_views"][0].to_list()
    view = "x/../../../../escaped"
    for path in dataset.glob("*/episodes.parquet"):
        frame = pl.read_parquet(path)
        frame.with_columns(pl.lit([view, *others]).alias("camera_views")).write_parquet(path)
    for path in dataset.glob("*/steps-*.parquet"):
        pl.read_parquet(path).rename({f"camera_{first}": f"camera_{view}"}).write_parquet(path)
    restamp(dataset)
    assert episodes_of(dataset)["camera_views"][0].to_list() == [view, *others]
    out = tmp_path / "deep" / "er" / "export"
    out.parent.mkdir(parents=True)
    with pytest.raises(UnsafePathError, match=r"episodes\.parquet: camera_views names .* outside"):
        export_lerobot(dataset, out, splits=None)
    assert not out.exists() and not any(tmp_path.rglob("escaped"))
