"""Temperature-and-bias calibration of failure logits."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fierce_train.evaluator.calibration import Calibrator, fit_calibrator, negative_log_likelihood


def expected_calibration_error(probabilities: np.ndarray, labels: np.ndarray) -> float:
    """Brute-force ECE: 10 equal-width bins on [0, 1] (p = 1 in the last), weighted by counts."""
    total = 0.0
    for b in range(10):
        low, high = b / 10, (b + 1) / 10
        members = [
            i for i, p in enumerate(probabilities) if low <= p < high or (b == 9 and p == 1.0)
        ]
        if members:
            confidence = sum(probabilities[i] for i in members) / len(members)
            frequency = sum(labels[i] for i in members) / len(members)
            total += len(members) / len(probabilities) * abs(frequency - confidence)
    return total


def miscalibrated(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Failure labels drawn from σ(z), given logits 3z - 1: the calibrated map is
    σ((ℓ + 1) / 3) = σ(ℓ / 3 + 1/3), so T = 3 and b = 1/3."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0.0, 2.0, n)
    labels = (rng.random(n) < 1.0 / (1.0 + np.exp(-z))).astype(np.float64)
    return 3.0 * z - 1.0, labels


def test_fit_recovers_temperature_and_bias_and_improves_held_out_ece():
    fit_logits, fit_labels = miscalibrated(seed=0, n=20_000)
    held_logits, held_labels = miscalibrated(seed=1, n=5_000)  # disjoint draw
    calibrator = fit_calibrator(fit_logits, fit_labels)
    # standard errors at n = 20000 are about 0.05 for T and 0.02 for b; tolerances are ~4 σ
    assert calibrator.temperature == pytest.approx(3.0, abs=0.2)
    assert calibrator.bias == pytest.approx(1 / 3, abs=0.08)
    assert calibrator.fitted_on == 20_000
    assert calibrator.note.startswith("fitted on 20000 samples")

    before = expected_calibration_error(Calibrator().apply(held_logits), held_labels)
    after = expected_calibration_error(calibrator.apply(held_logits), held_labels)
    assert before > 0.1
    assert after < 0.03
    assert negative_log_likelihood(calibrator, held_logits, held_labels) < negative_log_likelihood(
        Calibrator(), held_logits, held_labels
    )


def test_fit_from_a_previous_calibrator_reaches_the_same_optimum():
    logits, labels = miscalibrated(seed=2, n=2_000)
    fresh = fit_calibrator(logits, labels)
    warm = fit_calibrator(logits, labels, previous=Calibrator(0.5, -2.0, 10, "old"))
    assert warm.temperature == pytest.approx(fresh.temperature, rel=1e-6)
    assert warm.bias == pytest.approx(fresh.bias, abs=1e-6)


def test_fit_accepts_torch_tensors():
    logits, labels = miscalibrated(seed=3, n=2_000)
    from_numpy = fit_calibrator(logits, labels)
    from_torch = fit_calibrator(torch.tensor(logits, requires_grad=True), torch.tensor(labels))
    assert from_torch.temperature == pytest.approx(from_numpy.temperature)


PREVIOUS = Calibrator(temperature=2.0, bias=0.5, fitted_on=300, note="general calibrator")


def _assert_kept(result: Calibrator, previous: Calibrator, *words: str) -> None:
    assert (result.temperature, result.bias, result.fitted_on) == (
        previous.temperature,
        previous.bias,
        previous.fitted_on,
    )
    assert "previous calibrator kept" in result.note and "not refitted" in result.note
    for word in words:
        assert word in result.note


def test_too_few_samples_keeps_the_previous_calibrator():
    logits, labels = miscalibrated(seed=4, n=49)
    result = fit_calibrator(logits, labels, previous=PREVIOUS, min_samples=50, min_per_class=5)
    _assert_kept(result, PREVIOUS, "49 samples < min_samples 50")


def test_too_few_of_one_class_keeps_the_previous_calibrator():
    logits, labels = miscalibrated(seed=5, n=500)
    failures = np.flatnonzero(labels == 1)
    labels[failures[5:]] = 0.0  # 5 failures left
    result = fit_calibrator(logits, labels, previous=PREVIOUS, min_per_class=20)
    _assert_kept(result, PREVIOUS, "5 failure", "min_per_class is 20")


def test_too_little_data_without_previous_is_identity_and_says_why():
    result = fit_calibrator([0.0, 1.0, -1.0], [1, 0, 1])
    assert result.is_identity and result.fitted_on == 0
    assert "identity kept, not fitted" in result.note and "min_samples" in result.note


def test_episode_ids_count_episodes_not_queries():
    # 1000 queries from only 10 episodes: too little data for the default minimums
    logits, labels = miscalibrated(seed=6, n=1_000)
    episodes = np.repeat(np.arange(10), 100)
    labels = np.repeat(np.arange(10) % 2, 100).astype(float)
    result = fit_calibrator(logits, labels, previous=PREVIOUS, episode_ids=episodes)
    _assert_kept(result, PREVIOUS, "10 episodes < min_samples 50")
    with pytest.raises(ValueError, match="episode_ids"):
        fit_calibrator(logits, np.tile([0.0, 1.0], 500), episode_ids=episodes)


def test_separable_or_reversed_logits_keep_the_previous_calibrator():
    logits = np.concatenate([np.linspace(1, 3, 60), np.linspace(-3, -1, 60)])
    labels = np.concatenate([np.ones(60), np.zeros(60)])
    _assert_kept(fit_calibrator(logits, labels, previous=PREVIOUS), PREVIOUS, "separate")
    _assert_kept(fit_calibrator(-logits, labels, previous=PREVIOUS), PREVIOUS, "reversed")
    # overlapping but ordered against the labels: the best T > 0 is at infinity
    logits, labels = miscalibrated(seed=7, n=2_000)
    _assert_kept(fit_calibrator(-logits, labels, previous=PREVIOUS), PREVIOUS, "1/T <= 0")


def test_identity_calibrator_is_the_plain_sigmoid():
    identity = Calibrator()
    assert identity.is_identity and identity == Calibrator.identity()
    logits = np.array([-40.0, -2.0, 0.0, 0.7, 40.0])
    expected = [1.0 / (1.0 + math.exp(-x)) for x in logits]
    assert identity.apply(logits) == pytest.approx(expected, rel=1e-12)
    assert identity.apply(0.0) == 0.5
    tensor = torch.tensor(logits, requires_grad=True)
    out = identity.apply(tensor)
    assert isinstance(out, torch.Tensor) and out.requires_grad
    assert out.tolist() == pytest.approx(expected, rel=1e-12)


def test_apply_arithmetic():
    # σ(3 / 2 - 0.5) = σ(1)
    calibrator = Calibrator(temperature=2.0, bias=-0.5)
    assert calibrator.apply(3.0) == pytest.approx(1.0 / (1.0 + math.exp(-1.0)))
    assert calibrator.calibrated_logits(np.array([3.0, -1.0])).tolist() == [1.0, -1.0]


def test_serialization_round_trip():
    calibrator = Calibrator(temperature=2.7182818, bias=-0.125, fitted_on=1234, note="fitted on x")
    text = json.dumps(calibrator.to_dict())
    assert Calibrator.from_dict(json.loads(text)) == calibrator
    fitted = fit_calibrator(*miscalibrated(seed=8, n=500))
    assert Calibrator.from_dict(json.loads(json.dumps(fitted.to_dict()))) == fitted


def test_invalid_values_and_inputs_are_rejected():
    with pytest.raises(ValueError, match="temperature"):
        Calibrator(temperature=0.0)
    with pytest.raises(ValueError, match="bias"):
        Calibrator(bias=float("nan"))
    with pytest.raises(ValueError, match="missing keys"):
        Calibrator.from_dict({"temperature": 1.0, "bias": 0.0, "fitted_on": 0})
    with pytest.raises(ValueError, match="unknown keys"):
        Calibrator.from_dict({"temperature": 1.0, "bias": 0.0, "fitted_on": 0, "note": "", "x": 1})
    with pytest.raises(ValueError, match="labels"):
        fit_calibrator(np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="labels"):
        fit_calibrator(np.zeros(10), np.full(10, 0.5))
    with pytest.raises(ValueError, match="logits"):
        fit_calibrator(np.full(10, np.inf), np.zeros(10))
    with pytest.raises(ValueError, match="logits"):
        fit_calibrator(np.zeros((2, 5)), np.zeros((2, 5)))


@pytest.mark.sim
@pytest.mark.slow  # about 4 minutes on 2 cores, most of it recording the 160 rollouts
def test_calibration_fits_on_a_recorded_calib_split_and_lowers_held_out_ece(tmp_path):
    """The whole chain on a corpus the simulator records for it: one policy (the reference,
    so every verified calib execution is usable), calib and test about 60 executions each.
    `calibrate` with its default minimums (50 executions, 20 of each outcome) fits, and the
    calibrated snapshot's ECE on the held-out test split is below the uncalibrated one's."""
    from dataclasses import replace

    from fierce_data.audit.checks import audit_dataset
    from fierce_data.audit.report import write_report
    from fierce_data.dataset.split import SplitSpec
    from fierce_data.demo import SAMPLE_CONFIG
    from fierce_data.label.run import label_dataset
    from fierce_data.restore.run import restore
    from fierce_data.sim.peg_insert import CorpusSpec, reference_policy
    from fierce_data.sim.peg_insert_corpus import generate_corpus
    from fierce_data.source_config import load_config
    from fierce_train.evaluation.evaluate import score_snapshot
    from fierce_train.evaluator.config import TrainConfig
    from fierce_train.evaluator.snapshot import load_snapshot
    from fierce_train.evaluator.stages import (
        calibrate,
        model_config_for,
        train_general,
    )

    base = CorpusSpec()
    spec = replace(
        base,
        seed=2,
        rollouts=160,
        image_size=32,
        policies=(reference_policy(base),),
        interventions=(),
        unverified=(),
        branch_rollouts=(),
    )
    generate_corpus(tmp_path / "corpus", spec)
    dataset, samples = tmp_path / "dataset", tmp_path / "samples"
    ratios = {"train": 0.25, "test": 0.35, "calib": 0.4}
    restore(
        [tmp_path / "corpus"],
        load_config(SAMPLE_CONFIG),
        dataset,
        split_spec=SplitSpec(ratios=ratios),
    )
    write_report(dataset, audit_dataset(dataset))
    label_dataset(dataset, samples)
    raw = tmp_path / "raw"
    train_general(samples, raw, TrainConfig(epochs=4), model_config_for(samples, image_size=32))
    calibrated, note = calibrate(raw, samples, tmp_path / "calibrated")
    assert note.startswith("fitted"), note
    assert calibrated.card["calibration"]["executions"] >= 50
    runs = score_snapshot(load_snapshot(raw), samples, "test")  # same weights: score once
    assert len(runs) >= 50
    logits = np.concatenate([r["failure_logits"] for r in runs])
    failed = np.concatenate([np.full(len(r["failure_logits"]), 1 - r["outcome"]) for r in runs])
    ece = {
        "raw": expected_calibration_error(np.concatenate([r["scores"] for r in runs]), failed),
        "calibrated": expected_calibration_error(
            np.asarray(calibrated.calibrator.apply(logits), float), failed
        ),
    }
    assert ece["calibrated"] < ece["raw"], ece
