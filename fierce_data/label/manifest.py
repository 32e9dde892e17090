"""Reading a sample directory: its manifest, once its files are verified against it."""

from __future__ import annotations

import json
from pathlib import Path

from ..dataset.shards import MANIFEST
from ..dataset.verify import ensure_verified
from ..errors import FierceError


class NotASampleDirectoryError(FierceError, FileNotFoundError):
    """A directory that holds no finished sample directory of the label stage."""


def read_sample_manifest(samples: Path) -> dict:
    """The manifest of the sample directory ``samples``, once its files are verified against
    it (VerifyError naming each file that does not match)."""
    path = samples / MANIFEST
    if not path.is_file():
        raise NotASampleDirectoryError(f"{samples}: no {MANIFEST}; not a sample directory")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise NotASampleDirectoryError(f"{path}: unreadable: {err}") from None
    if not isinstance(data, dict) or data.get("table") != "samples":
        what = "a dataset's" if isinstance(data, dict) and data.get("format") else "not a sample"
        raise NotASampleDirectoryError(f"{samples}: {MANIFEST} is {what} manifest")
    ensure_verified(samples)
    return data
