"""The one base of the errors fierce raises about what it was given.

Every package raises its own error class (``LogError``, ``RldsError``, ``ConfigError``,
``ExportError``, ...), each naming the file, episode and field it concerns; all of them are
:class:`FierceError`, so the command line catches exactly this one type (and ``OSError``, for
the disk) and prints it as one line. Anything else is a bug and keeps its traceback.
"""


class FierceError(Exception):
    """Bad input or an unusable output: the message says which file and what is wrong."""
