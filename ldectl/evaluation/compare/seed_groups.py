"""Seed groups: registry runs that differ only in their training seed.

Two runs are seeds of one experiment when their algorithm, scenario,
formation and stored ``spec.yaml`` agree once the seed, the label and the
device are set aside. ``compare`` summarises a group over its seeds
(:func:`ldectl.evaluation.compare.payload.group_payload`); ``plot curves``
draws it as one line with a band.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import Any

import yaml

from ldectl.store.registry import Run

logger = logging.getLogger(__name__)

# Spec fields that do not make two runs different experiments: the seed is
# what a seed group varies, the label and device only say where and as what
# the run was trained.
_SEED_GROUP_IGNORED_FIELDS = ("seed", "name", "device")


def seed_group_key(run: Run) -> str | None:
    """What two runs must share to be seeds of one experiment, or None if unknown.

    The algorithm, scenario and formation from the manifest plus the stored
    ``spec.yaml`` with the seed, label and device removed, as canonical JSON.
    """
    manifest = run.manifest
    try:
        spec = yaml.safe_load(run.spec_text())
    except (OSError, yaml.YAMLError) as exc:
        logger.warning("run %s: cannot read its spec.yaml (%s); not grouping it by seed", run.id, exc)
        return None
    if isinstance(spec, dict):
        spec = {k: v for k, v in spec.items() if k not in _SEED_GROUP_IGNORED_FIELDS}
    identity = {
        "algo": manifest.get("algo"),
        "scenario": manifest.get("scenario"),
        "formation": manifest.get("formation"),
        "spec": spec,
    }
    return json.dumps(identity, sort_keys=True, default=str)


def group_by_seed(runs: Sequence[Any]) -> list[list[Any]]:
    """Runs (in the given order) that differ only by seed, as groups of two or more.

    Runs with the same seed and key are kept in one group (they are repeats,
    e.g. a resumed copy); groups keep the order of their first member.
    """
    buckets: dict[str, list[Any]] = {}
    for run in runs:
        key = seed_group_key(run)
        if key is not None:
            buckets.setdefault(key, []).append(run)
    return [members for members in buckets.values() if len(members) >= 2]
