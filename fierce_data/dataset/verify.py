"""Verifying a dataset or sample directory against its manifest: every file it lists, by size
and sha256, so a flipped byte on disk or in a copy is found before anything trains on it.

:func:`verify` hashes every listed file. :func:`ensure_verified` does so once: when every file
matches, it records the manifest's digest and each file's stamp in ``.work/verified.json``
(and in this process's memory, for a read-only directory), and later calls compare only
those. A file's stamp is its size, modification time, change time and inode: a write through
the file system changes the change time, which no program can set back (``touch -d`` and
``os.utime`` set the modification time and move the change time on), and a file replaced by
a rename has another inode. What the stamp does not catch: bytes that change below the file
system (a failing disk, a device written directly), a system clock set back to the recorded
change time, and a stamp file forged by someone who can write the directory; ``fierce
verify`` hashes every byte whatever the stamp says.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import FierceError
from ..hashing import sha256_file
from .shards import MANIFEST, atomic_write_json

VERIFIED = Path(".work") / "verified.json"


class VerifyError(FierceError, ValueError):
    """A directory whose files do not match its manifest, or that has no usable manifest."""


@dataclass(frozen=True)
class FileProblem:
    path: Path
    problem: str

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}"


def _listed(root: Path) -> tuple[bytes, list[dict]]:
    path = root / MANIFEST
    try:
        raw = path.read_bytes()
        files = json.loads(raw)["files"]
        if not isinstance(files, list) or not all(
            isinstance(f, dict) and {"path", "bytes", "sha256"} <= set(f) for f in files
        ):
            raise TypeError("every entry of 'files' needs path, bytes and sha256")
    except FileNotFoundError:
        raise VerifyError(
            f"{root}: no {MANIFEST}; not a fierce dataset or sample directory"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise VerifyError(f"{path}: not a readable fierce manifest: {err}") from None
    return raw, files


@dataclass(frozen=True)
class VerifyReport:
    files: int  # listed in the manifest
    problems: list[FileProblem]  # empty: every file matches


def verify(root: Path, progress: Callable[[int, int], None] | None = None) -> VerifyReport:
    """Every file the manifest of ``root`` lists that is missing, or differs in size or
    sha256. Raises VerifyError without a usable manifest."""
    raw, files = _listed(root)
    problems = []
    for done, entry in enumerate(files, 1):
        path = root / entry["path"]
        if not path.is_file():
            problems.append(FileProblem(path, "listed in the manifest but missing"))
        elif (size := path.stat().st_size) != entry["bytes"]:
            problems.append(FileProblem(path, f"{size} bytes, the manifest says {entry['bytes']}"))
        elif sha256_file(path) != entry["sha256"]:
            problems.append(FileProblem(path, "sha256 differs from the manifest's: corrupted"))
        if progress is not None:
            progress(done, len(files))
    if not problems:
        _record(root, raw, files)
    return VerifyReport(len(files), problems)


def mark_verified(root: Path) -> None:
    """Record that ``root``'s files are what its manifest lists (for its writer, which has
    just hashed every file it wrote)."""
    _record(root, *_listed(root))


_VERIFIED_HERE: dict[Path, dict] = {}  # root -> stamp, for directories this process cannot write


def _record(root: Path, raw: bytes, files: list[dict]) -> None:
    stamp = _stamp(root, raw, files)
    _VERIFIED_HERE[root.resolve()] = stamp
    with contextlib.suppress(OSError):  # read-only: the stamp in memory serves this process
        atomic_write_json(root / VERIFIED, stamp)


def _stamp(root: Path, raw: bytes, files: list[dict]) -> dict:
    stats = {}
    for entry in files:
        stat = (root / entry["path"]).stat()
        stats[entry["path"]] = [stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino]
    return {"manifest_sha256": hashlib.sha256(raw).hexdigest(), "files": stats}


def ensure_verified(root: Path) -> None:
    """Verify ``root`` unless it is unchanged since its last clean verification; raise
    VerifyError naming every file that does not match."""
    raw, files = _listed(root)
    try:
        stamp = _stamp(root, raw, files)
        if stamp == _VERIFIED_HERE.get(root.resolve()):
            return
        if json.loads((root / VERIFIED).read_text()) == stamp:
            _VERIFIED_HERE[root.resolve()] = stamp
            return
    except (OSError, ValueError):
        pass
    problems = verify(root).problems
    if problems:
        raise VerifyError(
            f"{root}: {len(problems)} file(s) do not match the manifest: "
            + "; ".join(map(str, problems))
        )


class NotADatasetError(FierceError, FileNotFoundError):
    """A directory that holds no finished fierce dataset."""


def read_manifest(root: Path) -> dict:
    """The manifest of the dataset directory ``root``, once its files are verified against it
    (:func:`ensure_verified`): what every stage that reads a dataset opens it with.
    NotADatasetError if there is none, it is unreadable, or it is another kind of manifest (a
    sample directory's, say); VerifyError naming each file that does not match it."""
    path = root / MANIFEST
    if not path.is_file():
        raise NotADatasetError(
            f"{root}: no {MANIFEST}; not a fierce dataset, or its restore did not finish"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise NotADatasetError(f"{path}: unreadable: {err}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != "fierce-dataset":
        kind = manifest.get("table") if isinstance(manifest, dict) else None
        raise NotADatasetError(
            f"{root}: not a fierce dataset ({MANIFEST} is "
            f"{'a ' + str(kind) + ' manifest' if kind else 'of another kind'})"
        )
    ensure_verified(root)
    return manifest
