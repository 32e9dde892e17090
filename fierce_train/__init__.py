"""fierce_train: the sample directories of the label stage in, an evaluator and a specialist out.

The package tree is the training pipeline, one package per stage, each importing only the
stages before it (``tests/test_layout.py`` checks it):

* :mod:`.data` - the sample loader (imports no other package of fierce_train);
* :mod:`.evaluator` - the progress/failure evaluator, its training stages and its scoring of
  executions (imports :mod:`.data`);
* :mod:`.evaluation` - the metrics and the evaluation table (imports :mod:`.data` and
  :mod:`.evaluator`);
* :mod:`.rl` - rewards relabelled from a frozen snapshot, the replay, the specialist and the
  refinement rounds (imports :mod:`.data` and :mod:`.evaluator`, never :mod:`.evaluation`).
"""
