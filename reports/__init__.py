"""HTML reports of experiment results: one self-contained offline file per experiment plus an index.

``python -m reports build [RESULTS_DIR...] [--out DIR]``; in Python :func:`build_reports`.
"""

from reports.build import BuildResult, build_reports

__all__ = ["BuildResult", "build_reports"]
