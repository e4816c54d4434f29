"""The episodes every entry flies: one seeded episode set, or one per paper scenario.

Every entry is evaluated on the *same* episode set (scenario, formation,
episode count, first episode seed), so episode ``k`` is the same episode for
every entry and paired statistics are valid. :func:`episodes_for` turns what
``ldectl compare`` was asked (a :class:`CompareRequest`) into that set,
filling in what was left out: the scenario and formation the runs share
(else the experiment defaults) and 100 episodes. ``--random N`` is one set of
N random scenarios, one episode each (drawn from the shipped ``random``
scenario, or from the random scenario ``--scenario`` names);
``--scenario all-paper`` is a :class:`ScenarioSweep`, one set per scenario
of the paper's comparison.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ldectl.errors import SpecError, UsageError
from ldectl.evaluation.compare.entries import Entry
from ldectl.specs.loading import load_scenario, shipped_names, spec_label

PAPER_SCENARIOS: tuple[str, ...] = tuple(f"s{i}" for i in range(1, 9))
"""The eight scenarios of the paper's collision-rate comparison (``--scenario all-paper``)."""

ALL_PAPER = "all-paper"
RANDOM_SCENARIO = "random"
"""The shipped random scenario ``--random N`` flies unless ``--scenario`` names another random one."""


@dataclass(frozen=True)
class EpisodeSet:
    """The episodes every entry is evaluated on: episode ``i`` uses seed ``seed + i``.

    ``scenario`` and ``formation`` are labels (a shipped name or a file's
    stem), as results and stored evals name them; ``scenario_ref`` and
    ``formation_ref`` are what to load when that differs (a YAML path).
    """

    scenario: str
    formation: str
    episodes: int
    seed: int
    random: bool = False
    scenario_ref: str | None = None
    formation_ref: str | None = None

    @classmethod
    def named(cls, scenario: str, formation: str, episodes: int, seed: int, random: bool = False) -> EpisodeSet:
        """An episode set from command-line references (names or YAML paths)."""
        return cls(spec_label(scenario), spec_label(formation), episodes, seed, random, scenario_ref=scenario,
                   formation_ref=formation)

    @property
    def scenario_source(self) -> str:
        return self.scenario_ref or self.scenario

    @property
    def formation_source(self) -> str:
        return self.formation_ref or self.formation

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise UsageError(
                f"episode count {self.episodes!r} must be a positive integer", "--episodes", "pass --episodes 1 or more"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise UsageError(f"seed {self.seed!r} must be a non-negative integer", "--seed", "pass --seed 0 or more")

    def describe(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "formation": self.formation,
            "episodes": self.episodes,
            "seed": self.seed,
            "random": self.random,
        }

    def matches(self, meta: Mapping[str, Any]) -> bool:
        """True if a stored eval's metadata describes exactly this episode set."""
        return (
            meta.get("scenario") == self.scenario
            and meta.get("formation") == self.formation
            and meta.get("episodes") == self.episodes
            and meta.get("seed") == self.seed
            and bool(meta.get("random", False)) == self.random
        )


@dataclass(frozen=True)
class ScenarioSweep:
    """One episode set per scenario, all with the same formation, episode count and seed."""

    scenarios: tuple[str, ...]
    formation: str
    episodes: int
    seed: int

    def episode_set(self, scenario: str) -> EpisodeSet:
        return EpisodeSet.named(scenario, self.formation, self.episodes, self.seed)


@dataclass
class CompareRequest:
    """What ``ldectl compare`` was asked, before defaults are filled in from the runs."""

    refs: Sequence[str]
    scenario: str | None = None
    random: int | None = None
    formation: str | None = None
    episodes: int | None = None
    seed: int = 0
    baseline: str | None = None

    def check_flags(self) -> None:
        """Reject flags that exclude each other, before any entry is resolved: ``--random`` takes a
        ``--scenario`` only when it names a random scenario (whose generator the N episodes draw from)."""
        if self.random is not None and self.scenario is not None and not is_random_scenario(self.scenario):
            raise UsageError(
                f"--random and --scenario {self.scenario} (a fixed scenario) both given", "--random",
                "pass one of them, or with --random a random scenario such as random-dense",
            )


def episodes_for(request: CompareRequest, entries: Sequence[Entry]) -> EpisodeSet | ScenarioSweep:
    """The episode set (or, for ``all-paper``, the sweep) ``request`` asks for, defaults filled in.

    The scenario and formation default to the ones all runs among ``entries``
    were trained on, else to the experiment defaults; the episode count to
    ``DEFAULT_EPISODES``.
    """
    # policies pulls in torch; importing it here keeps the seed grouping and
    # metric order of this package (used by `plot curves` and the tables) light.
    from ldectl.evaluation.policies import DEFAULT_EPISODES, DEFAULT_FORMATION, DEFAULT_SCENARIO

    request.check_flags()
    formation = request.formation or _common(entries, "formation", "--formation", DEFAULT_FORMATION)
    if request.random is not None:
        if request.episodes is not None and request.episodes != request.random:
            raise UsageError(
                f"--random {request.random} evaluates one episode per random scenario, but --episodes is {request.episodes}",
                "--episodes",
                "leave --episodes out with --random",
            )
        return EpisodeSet.named(request.scenario or RANDOM_SCENARIO, formation, request.random, request.seed, random=True)
    episodes = request.episodes or DEFAULT_EPISODES
    scenario = request.scenario or _common(entries, "scenario", "--scenario", DEFAULT_SCENARIO)
    if scenario == ALL_PAPER:
        return ScenarioSweep(PAPER_SCENARIOS, formation, episodes, request.seed)
    return EpisodeSet.named(scenario, formation, episodes, request.seed)


def is_random_scenario(ref: str) -> bool:
    """Whether ``ref`` (a shipped name or a YAML path) is a scenario of kind ``random``; a reference that does
    not load counts as random here, so its own loading error is the one reported."""
    if ref == ALL_PAPER:
        return False
    try:
        return getattr(load_scenario(ref), "kind", None) == "random"
    except SpecError:
        return True


def _common(entries: Sequence[Entry], key: str, flag: str, fallback: str) -> str:
    """The ``key`` (scenario or formation) every run among ``entries`` was trained on, else ``fallback``."""
    values = {str(e.run.manifest.get(key)) for e in entries if e.run is not None and e.run.manifest.get(key)}
    if len(values) > 1:
        raise UsageError(
            f"the runs were trained on different {key}s ({', '.join(sorted(values))})",
            flag,
            f"pass {flag} to choose the one to compare on",
        )
    if not values:
        return fallback
    value = values.pop()
    if value not in shipped_names(f"{key}s"):
        raise UsageError(
            f"the runs were trained on {key} {value!r} from a file, not a shipped one",
            flag,
            f"pass {flag} PATH to that YAML file",
        )
    return value
