"""``loadtwin bench``: the whole system measured against baselines in the same run.

Sections (``docs/performance.md``):

* ``twin`` — the twin's real-time factor at a 1 ms step, against real time
  (:mod:`loadtwin.studies.bench.twin`);
* ``batch`` — batch throughput of each estimator on a 1-hour, 1 kHz log and its peak memory,
  each in a fresh process, against its own streaming ``update`` loop and the log's size
  (:mod:`loadtwin.studies.bench.batch`);
* ``stream`` — the per-sample cost of :class:`~loadtwin.realtime.pipeline.AssessmentPipeline`
  against a straightforward per-sample NumPy implementation of the same mathematics
  (:mod:`loadtwin.studies.bench.baseline`, checked to give the same numbers)
  (:mod:`loadtwin.studies.bench.stream`);
* ``latency`` — send → published result over UDP at 1 kHz and the CPU share, against the
  transport alone (:mod:`loadtwin.studies.bench.latency`);
* ``accuracy`` — Ē and Ē_MvRMS of every benchmarked configuration on the twin's reproduction
  logs (:mod:`loadtwin.studies.bench.accuracy`).

:func:`run_bench` returns the JSON document; :func:`~loadtwin.studies.bench.report.markdown` renders
its tables and :func:`~loadtwin.studies.bench.report.update_section` writes them into README.md
between ``<!-- bench:start -->`` and ``<!-- bench:end -->``.

The package imports none of its modules: ``python -m loadtwin.studies.bench.batch`` and
``.latency`` (the fresh processes of two sections) load only what they measure.
"""
