"""Evaluator: the progress/failure evaluator, trained from sample directories, frozen in snapshots.

Takes: sample directories, through :mod:`fierce_train.data` (the only fierce_train package it
imports). Gives: versioned snapshots (weights, card naming the data they saw, calibrator) made by
the training stages general -> adapt -> calibrate -> refresh, and the scoring of a split's
executions by a snapshot's model, which evaluation, calibration and reward relabelling read.

* :mod:`.model` - the evaluator (encoder, progress head, latent predictor, causal risk head);
  :mod:`.backbones` (pretrained frame encoders), :mod:`.text` (task embeddings).
* :mod:`.losses` - the masked losses of the general objective.
* :mod:`.calibration` - temperature and bias of the failure logit.
* :mod:`.snapshot` - snapshots on disk.
* :mod:`.devices` - where the model runs.
* :mod:`.scoring` - executions of a split run through the model as when it scores.
* :mod:`.stages` - the training stages (``fierce train``, ``fierce train calibrate``).
"""
