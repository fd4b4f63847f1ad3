"""Studies at scale: a spec of factors → one cell per combination, run on dask.distributed,
cached per cell, resumable; a tidy table, a summary and plots.

``loadtwin study SPEC.toml`` (:mod:`loadtwin.commands.study`); the spec:
:mod:`~loadtwin.studies.study.spec`; the kinds of cell: :mod:`~loadtwin.studies.study.cells`;
the engine: :mod:`~loadtwin.studies.study.engine`; ``docs/studies.md``:
:mod:`~loadtwin.studies.study.docs`.
"""

from loadtwin.studies.study.engine import StudyResult, code_hash, run_study
from loadtwin.studies.study.spec import StudySpec, builtin_specs, load_spec, parse_spec

__all__ = [
    "StudyResult",
    "StudySpec",
    "builtin_specs",
    "code_hash",
    "load_spec",
    "parse_spec",
    "run_study",
]
