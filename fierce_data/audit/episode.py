"""What an audit check reads and what it emits.

:class:`EpisodeData` is the view of one episode the checks share: its row, its steps (sorted),
its declared command convention, vector columns as (N, D) matrices built once, the command's
canonical dimension kinds and the gripper command with its convention. :class:`Finding` is one
row of ``audit/findings.parquet`` (:data:`FINDING_SCHEMA`, :func:`findings_table`). The helpers
more than one check (and the report's plots) use: :func:`correlation` and :func:`paired_dims`,
the command and state dimensions to compare.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field

import numpy as np
import polars as pl
import pyarrow as pa

SEVERITIES = ("severe", "warning", "info")
FINDING_SCHEMA = pa.schema(
    [
        ("source", pa.string(), False),
        ("parent_id", pa.string()),
        ("field", pa.string(), False),
        ("check", pa.string(), False),
        ("severity", pa.string(), False),
        ("value", pa.float64()),
        ("evidence", pa.string(), False),
        ("first_ns", pa.int64()),  # the time range a finding covers (null: the whole episode)
        ("last_ns", pa.int64()),
    ]
)


@dataclass(frozen=True)
class Finding:
    source: str
    parent_id: str | None
    field: str
    check: str
    severity: str
    value: float | None
    evidence: str
    first_ns: int | None = None  # the time range it covers; None: the whole episode
    last_ns: int | None = None


def findings_table(findings: list[Finding]) -> pa.Table:
    return pa.Table.from_pylist([asdict(f) for f in findings], schema=FINDING_SCHEMA)


@dataclass
class EpisodeData:
    """What the checks see of one episode."""

    row: dict
    steps: pl.DataFrame
    convention: dict
    _matrices: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, row: dict, steps: pl.DataFrame) -> EpisodeData:
        """An episode row and its steps (sorted by step); a passive recording has an empty
        convention."""
        text = row.get("command_convention")
        return cls(row, steps.sort("step"), json.loads(text) if text else {})

    @property
    def has_command(self) -> bool:
        """False for a passive recording: no command column, no convention."""
        return self.row.get("command_convention") is not None

    @property
    def source(self) -> str:
        return self.row["source"]

    @property
    def parent_id(self) -> str:
        return self.row["parent_id"]

    def finding(
        self,
        field: str,
        check: str,
        severity: str,
        value: float | None,
        evidence: str,
        span: tuple[int, int] | None = None,
    ) -> Finding:
        return Finding(
            self.source,
            self.parent_id,
            field,
            check,
            severity,
            None if value is None else float(value),
            evidence,
            *(span or (None, None)),
        )

    def matrix(self, column: str) -> np.ndarray:
        """Rows of a vector column as (N, D) float64, NaN where null (built once per
        episode; checks must not modify it)."""
        if column not in self._matrices:
            self._matrices[column] = self._build_matrix(column)
        return self._matrices[column]

    def _build_matrix(self, column: str) -> np.ndarray:
        series = self.steps[column]
        width = series.dtype.size if hasattr(series.dtype, "size") else None
        values = series.to_list()
        width = width or next((len(v) for v in values if v is not None), 0)
        return np.array(
            [v if v is not None else [np.nan] * width for v in values], dtype=np.float64
        ).reshape(len(values), width)

    def column(self, column: str) -> np.ndarray:
        return self.steps[column].cast(pl.Float64).fill_null(np.nan).to_numpy()

    def kinds(self) -> list[str]:
        """Canonical command dimension kinds (the rotation block is 3 'angle' dims; none
        without a command)."""
        kinds = list(self.convention.get("raw_dim_kinds", []))
        if self.convention.get("canonical_rotation") == "axis_angle":
            first = kinds.index("angle")
            width = sum(1 for k in kinds if k == "angle")
            kinds = kinds[:first] + ["angle"] * 3 + kinds[first + width :]
        return kinds

    def gripper_command(self) -> np.ndarray | None:
        kinds = self.kinds()
        if "gripper" in kinds:
            return self.matrix("command")[:, kinds.index("gripper")]
        if "gripper_command" in self.steps.columns:
            return self.column("gripper_command")
        return None

    def gripper_convention(self) -> dict | None:
        if "gripper" in self.convention.get("raw_dim_kinds", []):
            return self.convention.get("gripper_convention")
        text = self.row.get("gripper_command_convention")
        return json.loads(text) if text else None


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) < 3 or a.std() < 1e-9 or b.std() < 1e-9:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


_AXIS = re.compile(r"(?:^|[._\[])(x|y|z)\]?$")


def paired_dims(ep: EpisodeData) -> list[tuple[int, int, str]]:
    """(command dim, state dim, name) pairs to compare: joints by name, end-effector
    positions by axis name (x, y, z); none without a command."""
    if not ep.has_command:
        return []
    kinds, state_names = ep.kinds(), list(ep.row["state_names"])
    command_names = list(ep.row["command_names"])
    if ep.convention["space"].startswith("joint"):
        return [
            (i, state_names.index(n), n)
            for i, n in enumerate(command_names)
            if n in state_names and kinds[i] == "angle"
        ]
    axes = {m.group(1): j for j, n in enumerate(state_names) if (m := _AXIS.search(n))}
    positions = [i for i, k in enumerate(kinds) if k == "position"][:3]
    return [(i, axes[a], a) for i, a in zip(positions, "xyz", strict=False) if a in axes]
