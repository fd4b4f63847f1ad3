"""Studies: what the library is checked and measured with, using it the way a user would.

Nothing in the library imports this package; it imports the library (``docs/architecture.md``).

* :mod:`~loadtwin.studies.reproduce`: the papers' figures and tables (``loadtwin reproduce``,
  ``docs/results.md``).
* :mod:`~loadtwin.studies.bench`: ``loadtwin bench`` (``docs/performance.md``), and the stand-alone
  benchmarks ``python -m loadtwin.studies.bench.estimators`` and
  ``python -m loadtwin.studies.bench.rtf``.
* :mod:`~loadtwin.studies.estimator_report`: the estimators on the twin (``docs/estimators.md``).
* :mod:`~loadtwin.studies.stability_validation`: the stability model on the twin (tip tests, COG
  check; ``docs/stability.md``).
* :mod:`~loadtwin.studies.breakdown`: the twin's effects one at a time (``docs/twin.md``).
"""
