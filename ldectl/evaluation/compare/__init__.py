"""Comparing policies on one seeded episode set: the library behind ``ldectl compare``.

Several entries (trained runs or classical controllers) are put side by side:

- ``entries``: what is compared (controllers, runs by id or label);
- ``episode_sets``: the *same* episode set for every entry, so episode ``k``
  is the same episode for every entry and paired statistics are valid, with
  the defaults taken from the runs, ``--random N`` and ``--scenario all-paper``;
- ``backend``: an entry's per-episode records, read back from a run's stored
  evaluation of exactly that set (and checkpoint) or flown afresh and stored
  under the run; controllers are never stored;
- ``seed_groups``: runs that differ only in their training seed;
- ``payload``: the summaries over episodes and seeds and the paired
  differences against a baseline;
- ``comparison``: the whole comparison, :func:`run_compare` for the CLI.

Every function returns plain JSON-ready dicts (the ``compare --json`` shape,
``schema_version`` added by the CLI); rendering lives in ``ldectl.report``::

    {"scenario", "formation", "episodes", "seed", "random",
     "entries": [{"entry", "label", "policy", "run_id", "algo", "seed", "eval_id", "reused",
                  "metrics": {key: {"mean", "std", "ci95": [lo, hi], "n"}}}],
     "groups":  [{"label", "algo", "members": [entry...], "run_ids", "seeds",
                  "metrics": {key: {"iqm", "mean", "ci95", "n_seeds"}},
                  "per_seed": {key: [value per member]}}],
     "baseline": entry,                                    # with a baseline only
     "paired":  {entry: {key: {"mean_diff", "ci95", "prob_improvement", "n",
                               "higher_is_better"}}}}      # with a baseline only

``--scenario all-paper`` gives ``{"formation", "episodes", "seed", "entries":
[entry...], "scenarios": {"s1": <the object above>, ..., "s8": ...}}``.
Metric keys are the aggregate names of docs/metrics.md plus ``episode_reward``; a metric
undefined in an episode (flight time of a failed one) is left out of its
``n``, and ``mean``/``std``/``ci95`` are ``null`` when it is never defined.
"""

from __future__ import annotations

from ldectl.evaluation.compare.backend import (
    Backend,
    EntryResult,
    RunnerBackend,
    evaluate_entry,
    find_stored_eval,
    metric_records,
)
from ldectl.evaluation.compare.comparison import Progress, compare, compare_scenarios, run_compare
from ldectl.evaluation.compare.entries import Entry, resolve_entries, resolve_with_baseline
from ldectl.evaluation.compare.episode_sets import (
    ALL_PAPER,
    PAPER_SCENARIOS,
    CompareRequest,
    EpisodeSet,
    ScenarioSweep,
    episodes_for,
)
from ldectl.evaluation.compare.payload import metric_order, paired_metrics, validate_metrics
from ldectl.evaluation.compare.seed_groups import group_by_seed, seed_group_key

__all__ = [
    "ALL_PAPER",
    "PAPER_SCENARIOS",
    "Backend",
    "CompareRequest",
    "Entry",
    "EntryResult",
    "EpisodeSet",
    "Progress",
    "RunnerBackend",
    "ScenarioSweep",
    "compare",
    "compare_scenarios",
    "episodes_for",
    "evaluate_entry",
    "find_stored_eval",
    "group_by_seed",
    "metric_order",
    "metric_records",
    "paired_metrics",
    "resolve_entries",
    "resolve_with_baseline",
    "run_compare",
    "seed_group_key",
    "validate_metrics",
]
