"""The source conventions registry: every declaration loads, is consistent and says where it
comes from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fierce_data.ingest.array_streams import _text
from fierce_data.restore.canonical import CommandLayout
from fierce_data.source_config import load_config

from .conftest import ROOT

SOURCES = sorted((ROOT / "manifests" / "sources").rglob("*.yaml"))
OXE = [p for p in SOURCES if p.parent.name == "oxe"]


def test_the_registry_covers_the_oxe_datasets():
    names = {load_config(p).source for p in OXE}
    assert len(names) >= 16
    assert {"bridge", "fractal", "kuka", "taco_play", "jaco_play", "droid"} <= names


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.stem)
def test_each_declaration_is_consistent(path: Path):
    config = load_config(path)
    names = config.command.names
    if names is not None:  # the layout (kinds, rotation block, units) builds for the names
        layout = CommandLayout.build(config.command, names)
        assert np.isfinite(layout.to_canonical(np.zeros((1, len(names))) + 0.5)).any()
    if config.format == "rlds":
        assert config.clock.fps and config.dataset
        for key in ("clock", "command"):
            assert config.provenance.get(key), f"{path.name}: no provenance for {key}"


def test_instructions_stored_as_code_points_are_decoded():
    codes = np.zeros(512, dtype=np.int32)
    codes[:5] = [ord(c) for c in "push "]
    assert _text(codes) == "push "
    assert _text("already text") == "already text"
