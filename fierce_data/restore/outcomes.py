"""Episode outcomes and their semantics (docs/design.md, "Outcomes").

``y`` is 1 or 0 only when the outcome is independently verified; otherwise it is null and the
claim is kept in ``outcome_reported``. Interventions / external stops and time-limit truncation
are never failures: their ``y`` is null whatever was claimed.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..dataset.schema import TERMINATIONS
from ..ingest.sidecars import OutcomeError

_SUCCESS_WORDS = {
    "success": True,
    "successful": True,
    "succeeded": True,
    "true": True,
    "1": True,
    "failure": False,
    "failed": False,
    "fail": False,
    "false": False,
    "0": False,
}


def parse_reported(value: object) -> bool | None:
    """A success claim from a topic value (bool, number or word); None if not a claim."""
    if isinstance(value, bool):
        return value
    word = str(value).strip().lower()
    if word in _SUCCESS_WORDS:
        return _SUCCESS_WORDS[word]
    raise OutcomeError(f"outcome value {value!r} is not a success / failure word")


@dataclass(frozen=True)
class Outcome:
    y: int | None
    verified: bool
    reported: str | None
    termination: str


def decide(
    reported: bool | None, verified: bool, termination: str | None, intervened: bool
) -> Outcome:
    """Apply the outcome rules to what the log and sidecar say."""
    if intervened:
        termination = "intervention"
    if termination is None:
        termination = {True: "success", False: "failure", None: "unknown"}[reported]
    assert termination in TERMINATIONS
    reported_word = None if reported is None else ("success" if reported else "failure")
    attributable = termination not in ("intervention", "truncation", "unknown")
    if reported is None or not verified or not attributable:
        return Outcome(None, False, reported_word, termination)
    if reported and termination != "success" or not reported and termination == "success":
        raise OutcomeError(f"success={reported} contradicts termination {termination!r}")
    return Outcome(int(reported), True, reported_word, termination)
