"""Audit: a source's declared conventions against what its restored data shows.

Takes: a dataset directory. Gives: findings ``(source, parent_id, field, check, severity,
value, evidence)`` in ``audit/findings.parquet``, with ``audit/report.json``, a readable
``audit/report.md`` and plots (:mod:`.report`). A ``severe`` finding masks the losses the field
feeds in the label stage. Each check is one function of one episode, in the module of its
concern: :mod:`.value_checks` (finite values, quaternion norms, invalid steps),
:mod:`.gripper_checks`, :mod:`.unit_checks` (angles, positions, the state's units),
:mod:`.command_checks` (action semantics, command = state, command timing, measured by
:mod:`.command_lag`) and :mod:`.stream_checks` (timestamps, clock skew, blank and frozen
streams), all reading the :class:`~.episode.EpisodeData` view and emitting
:class:`~.episode.Finding` rows (:mod:`.episode`). :mod:`.checks` holds the registry
(``CHECKS``, ``COMMAND_CHECKS``) and runs it over a dataset (:func:`~.checks.audit_dataset`);
a new check goes into the module of its concern and into ``CHECKS`` (docs/design.md).
"""
