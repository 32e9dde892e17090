"""The one base of the errors fierce raises about what it was given.

Every package raises its own error class (``LogError``, ``RldsError``, ``ConfigError``,
``ExportError``, ...), each naming the file, episode and field it concerns; all of them are
:class:`FierceError`, so the command line catches exactly this one type (and ``OSError``, for
the disk) and prints it as one line. Anything else is a bug and keeps its traceback.
:func:`describe_error` is how any exception reads in a quarantine reason: what ran out
(memory, the disk), never an empty message.
"""

from __future__ import annotations

import errno
import re


class FierceError(Exception):
    """Bad input or an unusable output: the message says which file and what is wrong."""


# what ran out, by errno: the C library's text for it, lower-cased
RAN_OUT = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded"}


def ran_out(err: BaseException) -> int | None:
    """ENOSPC or EDQUOT when ``err`` is an OSError saying the disk or the quota ran out: from
    its errno, or from its text (pyarrow's errors may carry the errno only in the message)."""
    if not isinstance(err, OSError):
        return None
    if err.errno in RAN_OUT:
        return err.errno
    text = " ".join(str(a) for a in err.args).lower()
    for code, message in RAN_OUT.items():
        if message in text or re.search(rf"\[errno {code}\]", text):
            return code
    return None


def describe_error(err: BaseException) -> str:
    """``err`` for a human, in one line: what ran out (memory, the disk and the file being
    written), the type when the message is empty, else ``Type: message``."""
    name = type(err).__name__
    lines = str(err).strip().splitlines()
    message = lines[0].strip() if lines else ""
    if isinstance(err, MemoryError) or name == "OutOfMemoryError":  # the latter: Ray's
        return f"ran out of memory ({name}{': ' + message if message else ''})"
    code = ran_out(err)
    if code is not None:
        filename = getattr(err, "filename", None)
        return RAN_OUT[code] + (f" writing {filename}" if filename else f" ({name})")
    return f"{name}: {message}" if message else f"{name} (no message)"
