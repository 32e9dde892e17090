"""Draft: a first source config for logs or a dataset that have none (``fierce config draft``).

Takes: a path ``fierce inspect`` reads (a log, a dataset, or a directory holding them). Gives:
a :class:`~fierce_data.draft.build.Draft`, the YAML text of a source config in which every
role (cameras and the clock, state, command and its chunk layout, gripper, stamps, task,
outcome, interventions) names the topic or feature that fits it, with what else was seen as
comments, and every declaration the data cannot settle (units, command space, frames,
rotations, gripper conventions, staleness limits) is a ``FILL-IN: ...`` placeholder that
:func:`fierce_data.source_config.parse_config` refuses until it is filled.

:mod:`.logs` and :mod:`.datasets` choose topics and features from the inspect report;
:mod:`.roles` writes a chosen role's keys and placeholders; :mod:`.evidence` words what the
sample showed; :mod:`.document` renders YAML with comments; :mod:`.build` puts them together.
Nothing here prints; ``cli/config.py`` writes the file.
"""

from .build import Draft, draft_config

__all__ = ["Draft", "draft_config"]
