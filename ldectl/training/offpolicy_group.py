"""The off-policy loop of a seed group: every member's iteration of :class:`~ldectl.training.offpolicy.OffPolicyTrainer`
at once, with one batched world step and one stacked update.

Per member, an iteration draws exactly what a single run of its seed draws,
from its own generators and in the same order (warm-up actions, exploration
noise, uniform replacements, replay minibatches), so member g's run is the
run its seed trains alone: bit for bit on one thread, where every grouped
product computes each member as the single run's product does.
"""

from __future__ import annotations

from typing import Any

import torch

from ldectl.algos.learner import Batch
from ldectl.training.exploration import mix_uniform_actions, uniform_actions
from ldectl.training.group import SeedGroup
from ldectl.training.offpolicy import OffPolicyTrainer


class OffPolicyGroup(SeedGroup):
    """G off-policy runs (the MADDPG family) in lockstep: members are :class:`OffPolicyTrainer` loops."""

    member_loop = OffPolicyTrainer

    def _member_actions(self, g: int, policy_actions: torch.Tensor | None) -> torch.Tensor:
        """Member g's commands (B, N, A) for this step, as :meth:`OffPolicyTrainer.iteration` draws them."""
        member: Any = self.members[g]
        c, t = member.counters, member.spec.training
        drone, space = member.scenario.drone, self.learner.action_space
        if c.frames < t.warmup_steps:
            drawn = uniform_actions((self.envs_per_member, self.world.num_agents), drone, member.generators["explore"],
                                    self.device)
            return space.clip(drawn)
        assert policy_actions is not None
        actions = space.with_noise(policy_actions[g], member.noise.std(c.frames), member.generators["explore"])
        if t.random_action_prob > 0.0:
            actions = mix_uniform_actions(actions, t.random_action_prob, drone, member.generators["explore"], space)
        return actions

    def iteration(self) -> None:
        members: list[Any] = self.members
        b, g_count = self.envs_per_member, self.size
        obs = self._obs
        assert obs is not None
        active = set(self.active())
        lead = members[0]
        # collect
        warm = lead.counters.frames < lead.spec.training.warmup_steps
        policy_actions = None if warm else self.learner.act_members(obs.map(lambda x: x.reshape(g_count, b, *x.shape[1:])))
        parts = []
        for g in range(g_count):
            if g in active:
                parts.append(self._member_actions(g, policy_actions))
            else:  # done: keep flying its envs without touching its generators
                parts.append(policy_actions[g] if policy_actions is not None
                             else torch.zeros(b, self.world.num_agents, self.world.action_dims, device=self.device))
        actions = torch.cat(parts).to(self.world.dtype)
        result = self.step_world(actions)
        rewards = self.learner.rewards_for(result)
        terminated = result.done & ~result.truncated
        for g in active:
            rows = slice(g * b, (g + 1) * b)
            members[g].replay.add(obs.map(lambda x, rows=rows: x[rows]), actions[rows], rewards[rows], result.team_reward[rows],
                                  result.obs.map(lambda x, rows=rows: x[rows]), terminated[rows])
        done = result.done
        if bool(done.any()):
            for g in active:
                member_done = done[g * b : (g + 1) * b]
                if bool(member_done.any()):
                    members[g]._finish_episodes(member_done)
            self._obs = self.world.observe()
        else:
            self._obs = result.obs

        # update (members are in lockstep: the same frames and replay sizes)
        c, t = lead.counters, lead.spec.training
        batch_size = lead.spec.algorithm.batch_size
        if c.frames >= t.warmup_steps and len(lead.replay) >= batch_size:
            c.update_credit += t.updates_per_step
            for g in range(1, g_count):
                members[g].counters.update_credit = c.update_credit
            while c.update_credit >= 1.0:
                for member in members:
                    member.counters.update_credit -= 1.0
                batch = Batch.stack([m.replay.sample(batch_size, m.generators["replay"]) for m in members])
                for g, stats in enumerate(self.learner.update_members(batch)):
                    if g in active:
                        members[g].add_update_stats(stats)

        # log, evaluate, checkpoint
        for g in sorted(active):
            members[g].log_eval_checkpoint_when_due({"replay_size": len(members[g].replay)})
