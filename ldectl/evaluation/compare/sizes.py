"""The swarm-size report: the same comparison flown at several formations (``compare --formation F ...``).

Each formation gets the comparison of :func:`~ldectl.evaluation.compare.run_compare`
(same entries, same seeded episodes, e.g. ``--random 100``); the payload puts
them side by side with each formation's swarm size N::

    {"scenario", "episodes", "seed", "random", "entries": [ref...],
     "sizes": [{"formation", "num_agents", "compare": <compare payload>}, ...]}   # in N order

:func:`size_rows` flattens it into one row per (entry, formation) with the
headline metrics of the table and figure (completion, collision, timeout,
flight time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from ldectl.errors import UsageError
from ldectl.evaluation.compare.episode_sets import CompareRequest
from ldectl.specs.loading import load_formation

SIZE_METRICS = ("completion_rate", "collision_rate", "timeout_rate", "flight_time_s")
"""The metrics of the swarm-size table and figure, in their order."""


def run_size_compare(request: CompareRequest, formations: Sequence[str], **compare_options: Any) -> dict[str, Any]:
    """Run ``request`` once per formation (``request.formation`` is replaced); the ``sizes`` payload above.

    Raises:
        UsageError: ``--scenario all-paper`` (one scenario set per formation would be a table of tables) or a
            formation given twice.
    """
    from ldectl.evaluation.compare.comparison import run_compare

    if request.scenario == "all-paper":
        raise UsageError("--scenario all-paper with several --formation", "--formation",
                         "compare sizes on one scenario (e.g. --random 100) or give one --formation")
    if len(set(formations)) != len(formations):
        raise UsageError(f"--formation repeats a formation: {', '.join(formations)}", "--formation", "give each once")
    sized = sorted(((load_formation(f).n_slots, k, f) for k, f in enumerate(formations)))
    sizes = []
    first: dict[str, Any] | None = None
    for n, _, formation in sized:
        payload = run_compare(replace(request, formation=formation), **compare_options)
        first = first or payload
        sizes.append({"formation": formation, "num_agents": n, "compare": payload})
    assert first is not None
    return {
        "scenario": first.get("scenario"),
        "episodes": first.get("episodes"),
        "seed": first.get("seed"),
        "random": first.get("random"),
        "entries": [e["entry"] for e in first.get("entries", [])],
        "sizes": sizes,
    }


def size_rows(payload: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (entry, formation): ``entry``, ``label``, ``algo``, ``formation``, ``num_agents`` and each of
    :data:`SIZE_METRICS` as its summary (``mean``, ``ci95``, ``n``), in entry order then N order."""
    rows = []
    for size in payload["sizes"]:
        for entry in size["compare"].get("entries", []):
            rows.append({
                "entry": entry["entry"], "label": entry.get("label") or entry["entry"], "algo": entry.get("algo"),
                "formation": size["formation"], "num_agents": size["num_agents"],
                **{metric: entry["metrics"].get(metric) for metric in SIZE_METRICS},
            })
    order = {ref: k for k, ref in enumerate(payload.get("entries", []))}
    return sorted(rows, key=lambda r: (order.get(r["entry"], len(order)), r["num_agents"]))
