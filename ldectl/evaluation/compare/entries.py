"""What ``ldectl compare`` puts side by side: entries, and how ENTRY strings name them.

An entry is a classical controller (by name) or a trained run of the registry
(by run id or label), optionally flown under a safety shield: ``RUN+cbf``,
``apf+cbf`` (run ids and labels never hold a ``+``, so the suffix is
unambiguous). :func:`resolve_entries` turns the command line's ENTRY strings
into entries; :func:`resolve_with_baseline` adds the ``--baseline`` entry to them.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

from ldectl.errors import UsageError
from ldectl.store.registry import RUN_ID_RE, Registry, Run


@dataclass
class Entry:
    """One thing being compared: a controller or a registry run."""

    ref: str
    """What the user typed (run id, label or controller name)."""
    policy: str
    """The controller name, or the run's algorithm."""
    run: Run | None = None
    """The :class:`ldectl.store.run.Run`, for a trained run."""
    shield: str | None = None
    """The safety shield the policy flies under (``cbf``), if any."""

    @property
    def run_id(self) -> str | None:
        return None if self.run is None else self.run.id

    @property
    def suffix(self) -> str:
        return f"+{self.shield}" if self.shield else ""

    @property
    def algo(self) -> str:
        return self.policy

    @property
    def key(self) -> str:
        """Identity for de-duplication: the run id or the controller name, with the shield."""
        return (self.run_id or f"controller:{self.policy}") + self.suffix

    @property
    def label(self) -> str:
        """Short display name: controller name, run label, or algorithm/seed/id suffix."""
        if self.run is None:
            return self.policy + self.suffix
        manifest = self.run.manifest
        if manifest.get("name"):
            return str(manifest["name"]) + self.suffix
        return f"{self.policy}/seed{manifest.get('seed')}/{self.run.id[-6:]}{self.suffix}"


def split_shield(ref: str, shields: Collection[str]) -> tuple[str, str | None]:
    """``RUN+cbf`` → (``RUN``, ``cbf``); a reference without a known shield suffix comes back whole."""
    base, plus, shield = ref.rpartition("+")
    if not plus:
        return ref, None
    if shield not in shields or not base:
        known = ", ".join(sorted(shields)) or "none"
        raise UsageError(f"unknown shield in {ref!r}", "ENTRY", f"append +SHIELD with one of: {known} (e.g. RUN+cbf)")
    return base, shield


def resolve_entries(refs: Sequence[str], registry: Registry | None, controllers: Collection[str],
                    shields: Collection[str] = ()) -> list[Entry]:
    """Turn command-line references into entries, dropping repeats (same run or controller, same shield).

    Controller names (``controllers``) win over run labels of the same
    spelling; a run id always names the run; a ``+SHIELD`` suffix (one of
    ``shields``) flies the entry under that shield. The registry (default: a
    :class:`~ldectl.store.registry.Registry` at its default root) is only
    opened when a reference is not a controller, so comparing controllers
    needs no registry.
    """
    if not refs:
        raise UsageError("nothing to compare", "ENTRY...", "pass run ids, labels or controller names (straight, apf)")
    entries: list[Entry] = []
    seen: set[str] = set()
    for ref in refs:
        base, shield = split_shield(ref, shields)
        if base in controllers and not RUN_ID_RE.match(base):
            entry = Entry(ref=ref, policy=base, shield=shield)
        else:
            if registry is None:
                registry = Registry()
            run = registry.get(base)
            entry = Entry(ref=ref, policy=str(run.manifest.get("algo") or "run"), run=run, shield=shield)
        if entry.key not in seen:
            seen.add(entry.key)
            entries.append(entry)
    return entries


def resolve_with_baseline(
    refs: Sequence[str], baseline: str | None, registry: Registry | None, controllers: Collection[str],
    shields: Collection[str] = (),
) -> tuple[list[Entry], Entry | None]:
    """The entries (the baseline appended unless listed) and the baseline's entry."""
    entries = resolve_entries([*refs, *([baseline] if baseline else [])], registry, controllers, shields)
    if baseline is None:
        return entries, None
    key = resolve_entries([baseline], registry, controllers, shields)[0].key
    return entries, next(e for e in entries if e.key == key)
