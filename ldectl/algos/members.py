"""The networks of G learners trained side by side, stacked, with each member's plain view and state.

:class:`MemberNetworks` is what a learner family that trains several seeds
in one process (``ldectl train --seeds``) keeps its networks in: every named
network stacked over the members (:func:`ldectl.nn.stacked.stack_members`),
optionally with a target copy (``target_<name>``), on one device. It
converts between the stacked form and what the rest of the project knows,
one member at a time: a plain module per member and name whose parameters
are views of the stacked ones (:meth:`MemberNetworks.view`, what evaluation
flies), and each member's state dicts in a single run's format
(:meth:`MemberNetworks.member_state`, what a checkpoint stores). A single run
is a group of one.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping, Sequence

import torch
from torch import nn

from ldectl.nn.stacked import load_member_state, member_state, member_view, stack_members


class MemberNetworks:
    """Named stacked networks of ``len(members)`` members (each a mapping name → plain module, one architecture).

    ``targets``: names that also get a ``target_<name>`` copy (gradients off), equal to the online network
    at the start.
    """

    def __init__(self, members: Sequence[Mapping[str, nn.Module]], *, targets: Sequence[str] = (),
                 device: torch.device | str = "cpu") -> None:
        if not members:
            raise ValueError("MemberNetworks needs at least one member")
        self.count = len(members)
        self._templates = {name: copy.deepcopy(module) for name, module in members[0].items()}
        self._stacked: dict[str, nn.Module] = {}
        for name in self._templates:
            self._stacked[name] = stack_members([m[name] for m in members]).to(device)
        for name in targets:
            target = copy.deepcopy(self._stacked[name])
            target.requires_grad_(False)
            self._stacked[f"target_{name}"] = target
        self._views: dict[int, dict[str, nn.Module]] = {}

    def __getitem__(self, name: str) -> nn.Module:
        return self._stacked[name]

    def get(self, name: str) -> nn.Module | None:
        return self._stacked.get(name)

    def __iter__(self) -> Iterator[str]:
        return iter(self._stacked)

    def items(self) -> list[tuple[str, nn.Module]]:
        return list(self._stacked.items())

    def names(self) -> list[str]:
        return list(self._stacked)

    def view(self, g: int, name: str) -> nn.Module:
        """Member g's network ``name`` as a plain module; its parameters are views that follow every update."""
        views = self._views.setdefault(g, {})
        if name not in views:
            template = self._templates[name.removeprefix("target_")]
            views[name] = member_view(self._stacked[name], g, copy.deepcopy(template))
        return views[name]

    def views(self, g: int) -> dict[str, nn.Module]:
        return {name: self.view(g, name) for name in self._stacked}

    def member_state(self, g: int) -> dict[str, dict[str, torch.Tensor]]:
        """Member g's state dict of every network (copies), with a single run's keys and shapes."""
        return {name: member_state(module, g) for name, module in self._stacked.items()}

    def load_member_state(self, g: int, state: Mapping[str, Mapping[str, torch.Tensor]], what: str) -> None:
        """Load member g from what :meth:`member_state` returned; ValueError naming the network that does not fit."""
        if set(state) != set(self._stacked):
            raise ValueError(f"state holds networks {sorted(state)}; a {what} has {sorted(self._stacked)}")
        for name, module in self._stacked.items():
            try:
                load_member_state(module, g, state[name])
            except ValueError as exc:
                raise ValueError(f"state of {name} does not fit this {what}: {exc}") from exc
