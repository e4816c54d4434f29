"""``ldectl report``: the report payload as figures, Markdown and HTML in one folder.

:func:`write_report` draws every figure the payload has data for
(:mod:`ldectl.report.sweep_figures`) and writes ``report.md`` and
``report.html`` with the same content (:mod:`ldectl.report.document`) and
the payload itself as ``report.json``. Numbers are IQMs over seeds with 95 %
bootstrap CIs in brackets; rates are shown as percentages. Every table that
has a paper number puts it beside ours; the reference controllers are rows
of their own; the cells not finished are listed at the end.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ldectl.errors import UsageError
from ldectl.report import require_matplotlib, sweep_figures
from ldectl.report.document import Document
from ldectl.report.style import algo_label, display_scale, metric_label

SCENARIO_METRICS = ("collision_rate", "completion_rate")
RANDOM_METRICS = ("flight_time_s", "energy_kj", "completion_rate", "collision_rate", "response_time_s")
ABLATION_METRICS = ("response_time_s", "completion_rate")


def _number(value: Any, metric: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    scaled = value * display_scale(metric)
    return f"{scaled:.1f}" if metric.endswith("_rate") else f"{scaled:.3g}"


def _summary(summary: Mapping[str, Any] | None, metric: str, centre: str = "iqm") -> str:
    if not summary or summary.get(centre) is None:
        return "–"
    text = _number(summary[centre], metric)
    ci = summary.get("ci95")
    if ci and ci[0] != ci[1]:
        text += f" [{_number(ci[0], metric)}, {_number(ci[1], metric)}]"
    seeds = summary.get("n_seeds")
    return f"{text} (n={seeds})" if seeds is not None else text


def _paper(claim: Mapping[str, Any]) -> str:
    metric = claim["metric"]
    if "range" in claim:
        text = f"{_number(claim['range'][0], metric)}–{_number(claim['range'][1], metric)}"
    elif "pm" in claim:
        text = f"{_number(claim['pm'][0], metric)} ± {_number(claim['pm'][1], metric)}"
    elif "at_least" in claim:
        text = f"≥ {_number(claim['at_least'], metric)}"
    elif "at_most" in claim:
        text = f"≤ {_number(claim['at_most'], metric)}"
    else:
        text = _number(claim["value"], metric) if metric.endswith(("_rate", "_s", "_kj")) else str(claim["value"])
    return f"{text} ({claim['source']})"


def _ours(claim: Mapping[str, Any]) -> str:
    ours, metric = claim.get("ours") or {}, claim["metric"]
    if "range" in ours:
        if ours["range"] is None:
            return "not in this sweep"
        lo, hi = ours["range"]
        return f"{_number(lo, metric)}–{_number(hi, metric)} over {ours['n_scenarios']} scenario(s)"
    if ours.get("iqm") is None:
        return "not in this sweep"
    return _summary({**ours, "n_seeds": ours.get("n_seeds")}, metric)


def _who(name: str) -> str:
    return f"preset {name}" if name in sweep_figures.PRESET_COLORS else " ".join(
        [algo_label(name.split(" ")[0]), *name.split(" ")[1:]])


def write_report(payload: Mapping[str, Any], out: Path) -> dict[str, Any]:
    """Write the report of ``payload`` into folder ``out``; returns the files written (``report --json`` adds the payload)."""
    require_matplotlib()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create {out}: {exc.strerror or exc}", "--out", "pass a writable folder") from None
    doc = Document(f"Sweep {payload['sweep']}: report")
    cells = payload["cells"]
    doc.paragraph(f"{cells['finished']} of {cells['total']} cells finished, read from the registry `{payload['registry']}`. "
                  "Numbers are interquartile means (IQM) over seeds with 95 % bootstrap confidence intervals in brackets "
                  "and n the number of seeds; rates are percentages. Reference controllers: "
                  f"{', '.join(payload['references']) or 'none'} (flown on the same episodes; mean over episodes).")
    figures: list[str] = []

    def figure(name: str, draw: Any, caption: str) -> None:
        path = draw(out / name)
        figures.append(path.name)
        doc.image(path.name, caption)

    _curves_section(doc, payload, figure)
    if "comparison" in payload:
        _comparison_section(doc, payload["comparison"], figure)
    if "ablation" in payload:
        _ablation_section(doc, payload["ablation"], figure)
    if "generalisation" in payload:
        _generalisation_section(doc, payload["generalisation"], figure)
    _training_section(doc, payload.get("training") or {})
    doc.heading("Cells not finished")
    missing = cells["missing"]
    if missing:
        doc.paragraph("These cells are left out of the numbers above where they have nothing stored yet; run "
                      "`ldectl sweep run` again to finish them.")
        doc.table(["cell", "state", "error"], [[m["label"], m["state"], m["error"] or ""] for m in missing])
    else:
        doc.paragraph("None: every cell is trained and evaluated.")
    (out / "report.md").write_text(doc.markdown(), encoding="utf-8")
    (out / "report.html").write_text(doc.html(), encoding="utf-8")
    (out / "report.json").write_text(json.dumps(payload, indent=1, default=str) + "\n", encoding="utf-8")
    return {"out": str(out), "files": ["report.md", "report.html", "report.json", *figures], "figures": figures}


def _curves_section(doc: Document, payload: Mapping[str, Any], figure: Any) -> None:
    doc.heading("Learning curves")
    doc.paragraph("Held-out completion rate and the swarm's episode reward (moving average) during training; the line is "
                  "the mean over seeds, the band their range (interquartile range from four seeds on).")
    for grid, by_scenario in (payload.get("curves") or {}).items():
        if any(series for series in by_scenario.values()):
            figure(f"curves_{grid}.png", lambda p, g=by_scenario, name=grid: sweep_figures.plot_learning_curves(
                g, p, f"Learning curves, grid {name}"), f"Learning curves of grid {grid}, one row per training scenario.")


def _comparison_section(doc: Document, comparison: Mapping[str, Any], figure: Any) -> None:
    series, scenarios, refs = comparison["series"], comparison["scenarios"], comparison["references"]
    doc.heading("Comparison per scenario")
    if scenarios:
        figure("scenario_bars.png", lambda p: sweep_figures.plot_scenario_bars(comparison, p, SCENARIO_METRICS),
               "Collision and completion rate per scenario (the paper's figure 7): bars are IQMs over seeds with 95 % CIs; "
               "the reference controllers are marked.")
    for metric in SCENARIO_METRICS:
        doc.paragraph(f"{metric_label(metric)} per scenario:")
        rows = [[_who(name)] + [_summary(comparison["per_scenario"][s].get(name, {}).get(metric), metric) for s in scenarios]
                for name in series]
        rows += [[f"{name} (reference)"] + [_summary(refs.get(s, {}).get(name, {}).get(metric), metric, "mean") for s in scenarios]
                 for name in sorted({n for s in scenarios for n in refs.get(s, {})})]
        doc.table(["learner", *scenarios], rows)
    paper = [c for c in comparison["paper"] if c["part"] == "comparison"]
    if paper:
        doc.paragraph("Against the paper (ranges over the scenarios the paper names):")
        doc.table(["learner", "metric", "scenarios", "paper", "ours"],
                  [[_who(c["subject"]), metric_label(c["metric"]), ", ".join(c["scenarios"]), _paper(c), _ours(c)] for c in paper])
    doc.heading("Aggregates over scenarios", level=3)
    doc.paragraph("After rliable: the IQM over every scenario and seed with a stratified bootstrap CI (seeds resampled within "
                  "each scenario), the probability that a run of the first learner beats one of another on a random "
                  "scenario, and performance profiles.")
    doc.table(["learner", *[f"IQM {metric_label(m)}" for m in SCENARIO_METRICS]],
              [[_who(name)] + [_summary({**comparison["aggregate"][m][name], "n_seeds": None}, m) for m in SCENARIO_METRICS]
               for name in series])
    improvement = comparison.get("improvement") or {}
    if improvement:
        rows = []
        for metric, pairs in improvement.items():
            for pair, value in pairs.items():
                p = value["probability"]
                ci = value["ci95"]
                rows.append([pair, metric_label(metric), "–" if p is None else f"{p:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]",
                             str(value["n_tasks"])])
        doc.table(["P(X > Y)", "metric", "probability [95 % CI]", "scenarios"], rows)
    if scenarios:
        figure("aggregates.png", lambda p: sweep_figures.plot_aggregates(comparison, p, SCENARIO_METRICS),
               "IQM over all scenarios and seeds (stratified bootstrap 95 % CI) and the probability of improvement.")
        figure("profiles.png", lambda p: sweep_figures.plot_profiles(comparison, p, SCENARIO_METRICS),
               "Performance profiles: the fraction of runs whose rate is at least (completion) or at most (collision) τ.")
    doc.heading("Random scenarios")
    table = comparison["random"]
    if table:
        figure("random.png", lambda p: sweep_figures.plot_random_bars(comparison, p, RANDOM_METRICS),
               "The seeded random scenarios: IQM over seeds with 95 % CIs; the paper's value as a black diamond.")
        claims = {(c["subject"], c["metric"]): c for c in comparison["paper"] if c["part"] == "random"}
        rows = []
        for name in [s for s in series if s in table]:
            rows.append([_who(name)] + [_summary(table[name].get(m), m) for m in RANDOM_METRICS])
            paper_row = [_paper(claims[(name, m)]) if (name, m) in claims else "" for m in RANDOM_METRICS]
            if any(paper_row):
                rows.append([f"{_who(name)}: paper"] + paper_row)
        for name, metrics in refs.get("random", {}).items():
            rows.append([f"{name} (reference)"] + [_summary(metrics.get(m), m, "mean") for m in RANDOM_METRICS])
        doc.table(["learner", *[metric_label(m) for m in RANDOM_METRICS]], rows)
    else:
        doc.paragraph("No random-scenario evaluation is stored yet.")


def _ablation_section(doc: Document, ablation: Mapping[str, Any], figure: Any) -> None:
    doc.heading("Reward ablation")
    scenarios, presets = ablation["scenarios"], ablation["presets"]
    if not scenarios:
        doc.paragraph("No ablation evaluation is stored yet.")
        return
    figure("ablation.png", lambda p: sweep_figures.plot_ablation(ablation, p, ABLATION_METRICS),
           "Response time and completion per reward preset of paper table 5 (the paper's figure 6).")
    for metric in ABLATION_METRICS:
        doc.paragraph(f"{metric_label(metric)} per preset:")
        doc.table(["preset", *scenarios], [[_who(p)] + [_summary(ablation["per_scenario"][s].get(p, {}).get(metric), metric)
                                                      for s in scenarios] for p in presets])
    if ablation["paper"]:
        doc.table(["preset", "metric", "paper", "ours", "note"],
                  [[_who(c["subject"]), metric_label(c["metric"]), _paper(c), _ours(c), c.get("note", "")] for c in ablation["paper"]])


def _generalisation_section(doc: Document, general: Mapping[str, Any], figure: Any) -> None:
    doc.heading("Swarm-size generalisation")
    formations = general["formations"]
    figure("generalisation.png", lambda p: sweep_figures.plot_generalisation(general, p, SCENARIO_METRICS),
           f"Policies trained on {', '.join(general['trained_on'])} flown on other swarm sizes.")
    header = ["learner", *[f"{f} ({general['drones'][f]})" for f in formations]]
    for metric in SCENARIO_METRICS:
        doc.paragraph(f"{metric_label(metric)} by formation (drones):")
        series = list(dict.fromkeys(s for f in formations for s in general["per_formation"].get(f, {})))
        rows = [[_who(name)] + [_summary(general["per_formation"][f].get(name, {}).get(metric), metric) for f in formations]
                for name in series]
        rows += [[f"{name} (reference)"] + [_summary(general["references"][f].get(name, {}).get(metric), metric, "mean")
                                            for f in formations]
                 for name in sorted({n for f in formations for n in general["references"].get(f, {})})]
        doc.table(header, rows)


def _training_section(doc: Document, training: Mapping[str, Any]) -> None:
    rows = training.get("paper") or []
    if not rows:
        return
    doc.heading("Training")
    table = []
    for claim in rows:
        ours = claim["ours"]
        summary = ours["summary"]
        text = "no runs on s7 / diamond-9" if not ours["runs"] else (
            f"{summary['iqm']:.0f} (IQM of {summary['n_seeds']} runs)" if summary else "never positive")
        if ours["never_positive"] and summary:
            text += f"; {ours['never_positive']} run(s) never positive"
        table.append([_who(claim["subject"]), claim.get("note", ""), _paper(claim), text])
    doc.table(["learner", "what", "paper", "ours"], table)
