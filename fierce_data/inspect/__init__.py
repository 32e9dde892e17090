"""Inspect: what a robot log or dataset holds, before any source config is written.

Takes: one input of any kind :mod:`fierce_data.ingest` reads (ROS 1 bags, ROS 2 bags in
sqlite3 or MCAP, bare MCAP files, RLDS / TFDS directories, LeRobot v2.x / v3.0 roots). Gives:
an :class:`~fierce_data.inspect.report.InputReport` (plain dataclasses, ``to_dict()`` for
JSON) with one stream per topic or feature: its type, message count, duration, rate and
jitter, header stamps against record time, numeric fields by source-config path with shapes,
names and value ranges, and frames with their encoding and size.

Counts, times and rates come from each input's index or metadata (:mod:`.ros`,
:mod:`.mcap_index`, :mod:`.rlds`, :mod:`.lerobot`); message contents from a bounded sample
(:mod:`.timing`: the first N messages of each stream and N spread over the input), decoded
with the same readers ``fierce restore`` uses; :mod:`.fields` walks the sampled values.
Nothing here prints; ``cli/inspect.py`` renders the report.
"""

from .report import InputReport, StreamReport
from .run import DEFAULT_SAMPLE, InspectError, find_inputs, inspect_input

__all__ = [
    "DEFAULT_SAMPLE",
    "InputReport",
    "InspectError",
    "StreamReport",
    "find_inputs",
    "inspect_input",
]
