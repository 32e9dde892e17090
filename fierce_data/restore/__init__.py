"""Restore: streams in, parent episodes (an episode row and a step table each) out.

Takes: the streams of one input (:mod:`fierce_data.ingest`) and its source config. Gives: per
parent episode one row of the episode table and the step table of
:mod:`fierce_data.dataset.schema`, or a quarantine record saying why it could not be restored.

* :mod:`.align` - one reference clock per episode; as-of alignment with a maximum age (never a
  later message); command chunks A_t known at t with their realized length.
* :mod:`.canonical`, :mod:`.rotations` - metres, radians, rotation vectors, gripper closedness
  in [0, 1]; the original convention is recorded beside every converted value.
* :mod:`.outcomes` - verified outcomes only; interventions and truncations are never failures.
* :mod:`.images` - frames as stored bytes (compressed frames kept as logged).
* :mod:`.episodes` - robot logs; :mod:`.synchronous` - RLDS shards and LeRobot data files.
* :mod:`.run` - ``fierce restore``: every input through the engine, resumable, then the
  dataset writer of :mod:`fierce_data.dataset`.
"""
