"""The look shared by every figure: one colour per algorithm, labels, figure defaults.

Colours are fixed per algorithm (not per plot), so LDE-MADDPG is the same blue
in training curves, bar charts and trajectory legends. The palette is the
colour-blind-safe Okabe-Ito set plus a few Tableau tones for the rest; the
non-learning controllers get greys and earth tones so they read as references.
Importing this module needs no matplotlib.
"""

from __future__ import annotations

from collections.abc import Iterable

ALGO_COLORS: dict[str, str] = {
    "lde-maddpg": "#0072B2",  # blue
    "gat-maddpg": "#56B4E9",  # sky blue
    "maddpg": "#D55E00",  # vermilion
    "mappo": "#009E73",  # bluish green
    "ippo": "#66A61E",  # leaf green
    "qmix": "#CC79A7",  # reddish purple
    "coma": "#E69F00",  # orange
    "tarmac": "#F0E442",  # yellow
    "roma": "#8C564B",  # brown
    "vdn": "#AA4499",  # purple, beside QMIX's reddish purple
    "straight": "#7F7F7F",  # grey
    "apf": "#4D4D4D",  # dark grey
    "cbf": "#A0A060",  # olive
}
"""Colour of each algorithm or controller, keyed by the name used in specs and on the command line."""

ALGO_LABELS: dict[str, str] = {
    "lde-maddpg": "LDE-MADDPG",
    "gat-maddpg": "GAT-MADDPG",
    "maddpg": "MADDPG",
    "mappo": "MAPPO",
    "ippo": "IPPO",
    "qmix": "QMIX",
    "coma": "COMA",
    "tarmac": "TarMAC",
    "roma": "ROMA",
    "vdn": "VDN",
    "straight": "straight",
    "apf": "APF",
    "cbf": "CBF",
}
"""How each algorithm is written in legends."""

# Colours for names outside the palette (user algorithms, unknown controllers),
# handed out in order of first use within one figure.
_EXTRA_COLORS = ("#1F77B4", "#2CA02C", "#9467BD", "#17BECF", "#BCBD22", "#E377C2", "#FF7F0E", "#393B79")

METRIC_LABELS: dict[str, str] = {
    "collision_rate": "collision rate (%)",
    "drone_collision_rate": "drone-drone collision rate (%)",
    "obstacle_collision_rate": "obstacle collision rate (%)",
    "episode_collision_rate": "episodes with a collision (%)",
    "completion_rate": "completion rate (%)",
    "mission_success_rate": "mission success rate (%)",
    "timeout_rate": "timeout rate (%)",
    "boundary_violation_rate": "boundary violation rate (%)",
    "flight_time_s": "flight time (s)",
    "arrival_time_s": "mean arrival time (s)",
    "energy_kj": "energy per drone (kJ)",
    "swarm_energy_kj": "swarm energy (kJ)",
    "response_time_s": "obstacle response time (s)",
    "unanswered_encounters": "unanswered encounters",
    "formation_error_m": "final formation error (m)",
    "min_separation_m": "min. drone separation (m)",
    "min_clearance_m": "min. obstacle clearance (m)",
    "path_length_m": "path length (m)",
    "episode_reward": "episode reward",
}
"""Axis label of each metric, with its unit."""

FIGURE_DPI = 160
"""Resolution of every saved figure (dots per inch)."""

RC_PARAMS: dict[str, object] = {
    "figure.dpi": FIGURE_DPI,
    "savefig.dpi": FIGURE_DPI,
    "savefig.bbox": "tight",
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.4,
}
"""Matplotlib settings applied (in a context) while a figure is drawn."""


def is_rate(metric: str) -> bool:
    """Rates are stored as fractions and drawn as percentages."""
    return metric.endswith("_rate")


def metric_label(metric: str) -> str:
    return METRIC_LABELS.get(metric, metric.replace("_", " "))


def display_scale(metric: str) -> float:
    """Factor from stored value to plotted value (100 for rates, else 1)."""
    return 100.0 if is_rate(metric) else 1.0


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


class Palette:
    """Colours for one figure: the fixed algorithm colours, then extras in order of first use."""

    def __init__(self) -> None:
        self._extra: dict[str, str] = {}

    def color(self, algo: str | None) -> str:
        key = (algo or "").lower()
        if key in ALGO_COLORS:
            return ALGO_COLORS[key]
        if key not in self._extra:
            self._extra[key] = _EXTRA_COLORS[len(self._extra) % len(_EXTRA_COLORS)]
        return self._extra[key]


def shades(base: str, count: int) -> list[str]:
    """``count`` variants of one colour, from the colour itself towards lighter tints.

    Used when several entries of one algorithm share a figure (e.g. two
    LDE-MADDPG runs with different hyperparameters), so they stay recognisably
    the same algorithm but can be told apart.
    """
    red, green, blue = (int(base[i : i + 2], 16) for i in (1, 3, 5))
    out = []
    for k in range(count):
        mix = 0.55 * k / max(count - 1, 1)
        out.append(
            "#" + "".join(f"{round(c + (255 - c) * mix):02X}" for c in (red, green, blue))
        )
    return out


def colors_for(algos: Iterable[str | None]) -> list[str]:
    """One colour per item of ``algos`` (repeated algorithms get lighter shades)."""
    palette = Palette()
    algos = list(algos)
    counts: dict[str, int] = {}
    for algo in algos:
        counts[algo or ""] = counts.get(algo or "", 0) + 1
    seen: dict[str, int] = {}
    out = []
    for algo in algos:
        key = algo or ""
        tones = shades(palette.color(algo), counts[key])
        out.append(tones[seen.get(key, 0)])
        seen[key] = seen.get(key, 0) + 1
    return out
