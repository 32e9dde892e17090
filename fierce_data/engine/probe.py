"""The check the Ray engine runs on every node before it dispatches a stage's first work item.

:func:`node_lacks` runs as a Ray task pinned to one node. This module imports only the
standard library and the Ray engine ships it by value (``register_pickle_by_value``), so that
a node whose interpreter cannot import this package, or what the stage needs, still answers
and says what it lacks.
"""

from __future__ import annotations

import os
import pickle


def node_lacks(paths: list[str], payloads: list[bytes]) -> str | None:
    """What this node lacks for the run, or None: the first of ``paths`` (absolute) that does
    not exist here (``cannot see PATH``), else the first module that unpickling the
    ``payloads`` (the stage and its first work item, pickled by the driver) fails to import
    (``cannot import MODULE``), else any other error unpickling them raises (``cannot load
    the stage: ...``)."""
    for path in paths:
        if not os.path.exists(path):
            return f"cannot see {path}"
    for payload in payloads:
        try:
            pickle.loads(payload)
        except ModuleNotFoundError as err:
            return f"cannot import {err.name or err}"
        except Exception as err:  # noqa: BLE001 - e.g. another version of the package
            return f"cannot load the stage: {type(err).__name__}: {err}"
    return None
