"""Reports: text tables of comparisons and paper-style figures.

Everything here draws what it is given: a compare payload, a run's training
records, a recorded trajectory; it evaluates nothing and opens no registry.
``tables`` renders compare payloads as rich tables (no extra dependency).
The figures live in ``style`` (one colour per algorithm, the figure defaults),
``bars`` (grouped bars with confidence intervals), ``curves`` (training curves
from ``metrics.jsonl``) and ``trajectory`` (flight paths and animations); they
need matplotlib, the ``plot`` extra. :func:`require_matplotlib` is the one
place that checks for it and turns its absence into a clear error, and it
selects the non-interactive Agg backend so figures render without a display.
"""

from __future__ import annotations

from types import ModuleType

from ldectl.errors import UsageError

PLOT_EXTRA_FIX = "pip install 'ldectl[plot]'"


def require_matplotlib() -> ModuleType:
    """Import matplotlib on the Agg backend, or raise UsageError (exit 2) saying how to get it."""
    try:
        import matplotlib
    except ImportError as exc:
        raise UsageError("plotting needs matplotlib", str(exc), PLOT_EXTRA_FIX) from None
    matplotlib.use("Agg", force=True)
    return matplotlib
