"""View: one episode, or a whole dataset, shown as what happened and why it is masked.

Takes: a restored dataset or a sample directory (the dataset it was labelled from found
through its manifest), one parent id and, optionally, evaluator scores of its executions.
Gives: a rerun recording of that episode on one timeline of its own clock, with a default
blueprint (``fierce view``), the corpus videos a Robometer-labelled sample directory matched
to it beside its camera (or, for a corpus video no parent accepted, its own recording), and a
static HTML report of a whole directory with images beside the page (``fierce report``).
Nothing here changes the data it reads.

* :mod:`.sources` - which directory is which: :func:`~.sources.open_sources` verifies the
  dataset and the samples against their manifests and ties a sample directory to its dataset.
* :mod:`.episode` - :func:`~.episode.load_episode`: one parent's episode row, steps, audit
  findings, the quarantine records of its input and its samples.
* :mod:`.logged` - the values as logged, undone from the convention recorded beside the
  canonical ones.
* :mod:`.scores` - evaluator scores of an episode's executions placed on its clock.
* :mod:`.corpus` - the corpus videos of a sample directory labelled with a corpus: their match
  records, samples and frames decoded again.
* :mod:`.recording` - the rerun recording (the optional ``[view]`` extra), sent with
  :mod:`.columns`; :mod:`.corpus_recording` its corpus videos, :mod:`.summary` its Markdown
  summary and :mod:`.blueprint` its default layout.
* :mod:`.report` - the report's numbers and example episodes; :mod:`.report_html` the page;
  :mod:`.thumbnails` the frame strips.
"""
