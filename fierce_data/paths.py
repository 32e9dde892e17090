"""Paths that come from data: a file the user did not write may name other files (a path
template in a dataset's metadata, a video column, a camera name that becomes a folder), and
every such path must stay inside the folder it belongs to.

:func:`contained` is the one check. It is lexical: the path as the file names it, with ``.``
and ``..`` resolved against the folder, must lie inside the folder; an absolute path never
does. Symbolic links already on disk are not followed for the check: a link the user placed
(a Hugging Face cache snapshot links every file to ``../../blobs/``) is theirs to place, what
a data file writes is not.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import FierceError


class UnsafePathError(FierceError):
    """A path read from a data file that leads outside the folder it must stay in."""


def contained(root: Path, relative: object, *, source: Path | str, field: str) -> Path:
    """``root / relative``, or UnsafePathError naming ``source`` (the file that gave the path)
    and ``field`` (where in it) when that leads outside ``root``."""
    text = str(relative)
    base = os.path.normpath(os.path.abspath(root))
    joined = os.path.normpath(os.path.join(base, text))
    if "\0" in text or Path(text).is_absolute() or os.path.commonpath([base, joined]) != base:
        raise UnsafePathError(
            f"{source}: {field} names {text!r}, which leads to {joined} outside {base}"
        )
    return Path(root) / os.path.relpath(joined, base)
