"""The LeRobot feature set of an export.

Besides lerobot's ``observation.images.<view>``, ``observation.state`` and ``action``, every
frame names its parent and split (``fierce.parent_id``, ``fierce.split``): per-frame features
are what lerobot's ``lerobot-edit-dataset`` split / delete / merge carry over (they rebuild the
episode metadata and drop extra files). Other per-frame FIERCE columns: ``fierce.step``,
``fierce.decision``, ``fierce.chunk_length``, ``fierce.outcome`` (-1 unknown),
``fierce.remaining_steps`` when T_max is known for all episodes, and with labels
(:mod:`.labels`) ``fierce.progress_target``, ``fierce.mask_<loss>`` and
``fierce.failure_weight``.
"""

from __future__ import annotations

from ..label.rules import LOSSES


def _label_features(with_labels: bool) -> dict:
    if not with_labels:
        return {}
    scalar = {"shape": (1,), "names": None}
    return {
        "fierce.progress_target": {"dtype": "float32", **scalar},
        **{f"fierce.mask_{loss}": {"dtype": "bool", **scalar} for loss in LOSSES},
        "fierce.failure_weight": {"dtype": "float32", **scalar},
    }


def feature_set(
    first: dict,
    image_shape: tuple[int, int, int],
    views: list[str],
    with_remaining: bool,
    with_labels: bool = False,
) -> dict:
    features = {
        f"observation.images.{view}": {
            "dtype": "video",
            "shape": image_shape,
            "names": ["height", "width", "channels"],
        }
        for view in views
    }
    features["observation.state"] = {
        "dtype": "float32",
        "shape": (len(first["state_names"]),),
        "names": list(first["state_names"]),
    }
    features["action"] = {
        "dtype": "float32",
        "shape": (len(first["command_names"]),),
        "names": list(first["command_names"]),
    }
    features["fierce.parent_id"] = {"dtype": "string", "shape": (1,), "names": None}
    features["fierce.split"] = {"dtype": "string", "shape": (1,), "names": None}
    features["fierce.step"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["fierce.decision"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["fierce.chunk_length"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["fierce.outcome"] = {"dtype": "int64", "shape": (1,), "names": None}
    if with_remaining:
        features["fierce.remaining_steps"] = {"dtype": "int64", "shape": (1,), "names": None}
    return {**features, **_label_features(with_labels)}
