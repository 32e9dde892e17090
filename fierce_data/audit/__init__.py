"""Audit: a source's declared conventions against what its restored data shows.

Takes: a dataset directory. Gives: findings ``(source, parent_id, field, check, severity,
value, evidence)`` in ``audit/findings.parquet``, with ``audit/report.json``, a readable
``audit/report.md`` and plots (:mod:`.report`). A ``severe`` finding masks the losses the field
feeds in the label stage. Each check is one function of one episode in :mod:`.checks`; a new
check goes there and into its list (docs/design.md).
"""
