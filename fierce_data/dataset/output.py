"""Output directories that fierce writes (a dataset, a sample directory): one writer at a time,
and nothing removed that fierce did not write.

* **Lock.** :func:`exclusive` holds an ``flock`` on ``OUT/.work/lock`` for the whole run; a
  second run into the same directory fails at once naming the holder. The kernel releases it
  when the holder dies, even by ``kill -9``, so no stale lock is left to remove by hand.
* **Journal.** :class:`OutputFiles` names every file in ``OUT/.work/written.txt`` before the
  file is created, so the files of a killed run are known to the next one.
* **Cleanup.** Only files named by the previous manifest or by the journal, and not written
  again, are removed (with the temporary files of killed writers beside them); never a path
  that leads out of ``OUT`` (a symlinked split directory is refused before anything is written).
* **Foreign directories.** :func:`check_target` refuses a directory that holds something else:
  someone's files, a LeRobot dataset, the other kind of fierce directory, or (unless told to
  overwrite) a dataset of another source.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import FierceError
from .schema import SPLITS
from .shards import named_error

LOCK = Path(".work") / "lock"
JOURNAL = Path(".work") / "written.txt"


class OutputError(FierceError, RuntimeError):
    """An output directory that cannot be written safely (locked, or leading elsewhere)."""


@contextmanager
def _naming(path: Path) -> Iterator[None]:
    """A block writing ``path`` in place: an OSError that names no file (a full disk's)
    raised naming it and saying what ran out."""
    try:
        yield
    except OSError as err:
        if err.filename is not None:
            raise
        raise named_error(err, path, " while writing it") from err


@contextmanager
def exclusive(root: Path) -> Iterator[None]:
    """Hold ``root``'s lock for the duration; raise OutputError if another run holds it."""
    path = root / LOCK
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = path.open("a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise OutputError(
                f"{root}: another fierce run ({holder}) is writing into this directory; "
                "wait for it or choose another --out"
            ) from None
        with _naming(path):
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()}\n")
            handle.flush()
        yield
    finally:
        handle.close()  # releases the lock


class OutputFiles:
    """The files one run writes into ``root``: a journal of their names, and the cleanup of
    what an earlier run wrote and this one did not. ``previous`` are the relative paths the
    directory's last manifest lists."""

    @classmethod
    def start(cls, root: Path) -> OutputFiles:
        """Begin a run into ``root``: the files its manifest lists are remembered for the
        cleanup, a split directory leading out of it is refused before anything is written,
        and the manifest goes (never a manifest beside half-written files)."""
        files = cls(root, manifest_files(root))
        for split in SPLITS:
            files.inside(root / split)
        (root / "manifest.json").unlink(missing_ok=True)
        return files

    def __init__(self, root: Path, previous: Iterable[str] = ()):
        self.root = root
        self._resolved_root = root.resolve()
        self.journal = root / JOURNAL
        known = set(previous)
        if self.journal.exists():  # a killed run's files
            known |= {line for line in self.journal.read_text().splitlines() if line}
        self.earlier = known
        self.written: set[str] = set()
        self.journal.parent.mkdir(parents=True, exist_ok=True)
        with _naming(self.journal):
            self.journal.write_text("".join(f"{name}\n" for name in sorted(known)))

    def inside(self, path: Path) -> Path:
        """``path`` if it stays inside the output directory once symlinks are resolved."""
        if not path.resolve().is_relative_to(self._resolved_root):
            raise OutputError(
                f"{path} leads outside {self.root} (to {path.resolve()}); refusing to write there"
            )
        return path

    def create(self, path: Path) -> Path:
        """Record ``path`` before it is written; return it."""
        self.inside(path.parent)
        name = str(path.relative_to(self.root))
        if name not in self.written:
            self.written.add(name)
            with _naming(self.journal), self.journal.open("a") as journal:
                journal.write(f"{name}\n")
        return path

    def remove_stale(self) -> list[str]:
        """Remove what an earlier run wrote and this one did not, and temporary files of
        killed writers beside any file of either; return the removed names."""
        removed = []
        for name in sorted(self.earlier - self.written):
            path = self.root / name
            if path.is_symlink() or path.is_file():
                self.inside(path.parent)
                path.unlink()
                removed.append(name)
        for name in sorted(self.earlier | self.written):
            path = self.root / name
            if path.parent.is_dir():
                self.inside(path.parent)
                for tmp in path.parent.glob(f".{path.name}.*.tmp"):
                    tmp.unlink()
                    removed.append(str(tmp.relative_to(self.root)))
        return removed

    def finish(self) -> None:
        """The manifest is written: it is the record now."""
        self.journal.unlink(missing_ok=True)


def manifest_files(root: Path) -> list[str]:
    """The relative paths a directory's manifest lists (none if it has no readable one)."""
    try:
        manifest = json.loads((root / "manifest.json").read_text())
        return [entry["path"] for entry in manifest.get("files", [])]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return []


def check_target(root: Path, kind: str, source: str | None = None, overwrite: bool = False) -> None:
    """Refuse to write a fierce ``kind`` ("dataset", "samples" or "rewards") into ``root`` when it
    holds something else: a non-empty directory that fierce did not write (no manifest, no
    ``.work/``), a LeRobot dataset, a fierce directory of the other kind, or, unless
    ``overwrite``, a dataset restored from another source."""
    if not root.exists() or not any(root.iterdir()):
        return
    if (root / "meta" / "info.json").exists():
        raise OutputError(f"{root} is a LeRobot dataset; write into a new directory")
    manifest_path = root / "manifest.json"
    if not manifest_path.exists():
        if (root / ".work").is_dir():
            return  # a run of ours that did not finish
        raise OutputError(
            f"{root} is not empty and holds no fierce {kind}; use a new or empty directory"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        return  # a damaged manifest of ours: it is rewritten
    if not isinstance(manifest, dict):
        manifest = {}
    if manifest.get("table") in ("samples", "rewards"):
        found = manifest["table"]
    elif manifest.get("format") == "fierce-dataset":
        found = "dataset"
    else:
        raise OutputError(f"{root} holds a manifest.json that is not fierce's; use another one")
    if found != kind:
        raise OutputError(f"{root} holds fierce {found}, not {kind}; use another directory")
    theirs = (manifest.get("config") or {}).get("source")
    if kind == "dataset" and source is not None and theirs != source and not overwrite:
        raise OutputError(
            f"{root} holds the dataset of source {theirs!r}, this config restores {source!r}; "
            "choose another --out, or pass --overwrite to replace it"
        )
