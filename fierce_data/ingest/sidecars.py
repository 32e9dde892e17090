"""Outcome sidecars: what a JSON or YAML file beside a log says about its episodes.

A sidecar may claim success, say whether that claim was independently verified, name the
termination kind and the declared time limit T_max, and record the policy and collection round
that produced the rollout; for a log of several episodes it lists one entry per episode. What
the claims mean is decided in :mod:`fierce_data.restore.outcomes`; here they are only read and
validated (a bad file is an :class:`OutcomeError` naming it and every offending key). Unknown
keys are refused, except ``sim_reward``: the simulator corpus's per-step shaped reward
(:mod:`fierce_data.sim.peg_insert_log`), a diagnostic no stage reads.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import FierceError
from ..paths import contained
from ..source_config import Termination

INT32_MAX = 2**31 - 1  # the episode table stores rounds and T_max steps as int32
MAX_SECONDS = 1e9  # T_max in integer nanoseconds must fit int64 (about 292 years)


class OutcomeError(FierceError, ValueError):
    """A sidecar or outcome message that cannot be interpreted."""


class SidecarEpisode(BaseModel):
    """What a sidecar may say about one episode."""

    model_config = ConfigDict(extra="forbid")
    success: bool | None = None
    verified: bool = False
    termination: Termination | None = None
    t_max_s: float | None = Field(None, gt=0, le=MAX_SECONDS, allow_inf_nan=False)
    t_max_steps: int | None = Field(None, gt=0, le=INT32_MAX)
    policy_id: str | None = None
    round: int | None = Field(None, ge=0, le=INT32_MAX)
    task: str | None = None


class Sidecar(SidecarEpisode):
    episodes: list[SidecarEpisode] | None = None
    # the simulator's shaped reward per control step (fierce_data.sim.peg_insert_log): read
    # only by the oracle reward of fierce_train.rl.oracle, never by restore or label
    sim_reward: list[float] | None = None

    def for_episode(self, index: int, count: int) -> SidecarEpisode:
        if self.episodes is None:
            if count > 1:
                raise OutcomeError(f"sidecar describes one episode, the log holds {count}")
            return self
        if len(self.episodes) != count:
            raise OutcomeError(
                f"sidecar lists {len(self.episodes)} episodes, the log holds {count}"
            )
        return self.episodes[index]


def sidecar_path(log_path: Path, template: str) -> Path:
    """Where ``template`` puts the sidecar of ``log_path``: formatted with the log's
    ``{stem}`` and ``{name}``, and inside the log's folder (UnsafePathError otherwise: a
    format spec can pad or cut a name into ``..``)."""
    stem = log_path.name if log_path.is_dir() else log_path.stem
    relative = template.format(stem=stem, name=log_path.name)
    return contained(log_path.parent, relative, source=log_path, field="outcome.sidecar")


def read_sidecar(path: Path) -> Sidecar | None:
    """The sidecar at ``path`` (JSON or YAML), or None if there is none."""
    if not path.exists():
        return None
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
        return Sidecar.model_validate(data)
    except (OSError, UnicodeDecodeError) as err:
        raise OutcomeError(f"{path}: unreadable sidecar: {err}") from None
    except json.JSONDecodeError as err:  # the location, never the file's content
        raise OutcomeError(
            f"{path}: not valid JSON at line {err.lineno}, column {err.colno}: {err.msg}"
        ) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "syntax error"
        raise OutcomeError(f"{path}: not valid YAML{where}: {problem}") from None
    except ValidationError as err:
        keys = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        raise OutcomeError(f"{path}: invalid sidecar: {keys}") from None
