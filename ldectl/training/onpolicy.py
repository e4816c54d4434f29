"""The on-policy loop: collect a rollout of T batched steps, learn from it once, throw it away (MAPPO, IPPO,
TarMAC, COMA).

One iteration: T = ``algorithm.rollout_steps`` times (the learner draws
commands from its stochastic policy → one batched world step → the
learner's learning rewards for it → where an episode was truncated, keep the
observation it ended in → log and restart the finished slots), then one
learner update on the rollout (epochs × minibatches of gradient steps), then
the ``update`` record, held-out evaluation and checkpoint whose frame counts
came due.

Checkpoints fall only between iterations, at rollout boundaries: a rollout
is never half-collected when the state is saved, so nothing of it needs
saving, and a resumed run (networks, optimisers, normaliser moments,
generators, counters and the world's tape) continues bit for bit. A stop
request (Ctrl-C) takes effect when the current rollout and its update end.
"""

from __future__ import annotations

from typing import Any

import torch

from ldectl.algos.coma import check_velocity_set
from ldectl.algos.rollout import Rollout
from ldectl.sim.types import Observation
from ldectl.specs.experiment import ExperimentSpec
from ldectl.specs.resolve import inline_specs
from ldectl.training.lifecycle import TrainingLoop
from ldectl.training.seeds import STREAM_EXPLORE, STREAM_REPLAY


class OnPolicyTrainer(TrainingLoop):
    """The lifecycle plus rollout collection and one update per rollout.

    Streams: ``explore`` draws the policies' samples, ``minibatch`` the order in
    which an update visits a rollout (the stream the off-policy loop's replay
    draws from, as both pick what is learnt from).
    """

    streams = {"explore": STREAM_EXPLORE, "minibatch": STREAM_REPLAY}

    def __init__(self, spec: ExperimentSpec, **kwargs: Any) -> None:
        spec = inline_specs(spec)
        actions = getattr(spec.algorithm, "actions", None)
        if actions is not None:  # a discrete velocity set must fit this scenario's drones and arrival ball
            scenario = spec.scenario
            check_velocity_set(actions, scenario.drone, dt=scenario.episode.dt, arrival_radius=scenario.reward.arrival_radius)
        super().__init__(spec, **kwargs)
        self.rollout_steps: int = self.spec.algorithm.rollout_steps

    def begin(self) -> None:
        """Start every slot's first episode; with ``stagger_starts``, slot b then hovers b·max_steps/B steps.

        The hovering is flown with the world's tape running, so a resumed run
        rebuilds it exactly; it is not collected and not counted as frames.
        Slot b's episode is restarted (same seed) S − s_b steps into S steps of
        hover, S the largest lag, which leaves it s_b steps into its episode.
        """
        super().begin()
        if not getattr(self.spec.algorithm, "stagger_starts", False):
            return
        w = self.world
        lag = torch.div(torch.arange(w.num_envs) * w.max_steps, w.num_envs, rounding_mode="floor").to(w.device)
        total = int(lag.max())
        hover = torch.zeros(w.num_envs, w.num_agents, w.action_dims, device=w.device, dtype=w.dtype)
        seeds = w.seeds.cpu()
        for k in range(total):
            starting = (total - lag) == k
            if k > 0 and bool(starting.any()):
                w.reset_at(starting, seeds[starting.cpu()])
                self.tape.restart(starting)
            self.tape.record(hover)
            w.step(hover)
            self.tape.advance()
        fresh = lag == 0
        if total > 0 and bool(fresh.any()):
            w.reset_at(fresh, seeds[fresh.cpu()])
            self.tape.restart(fresh)
        self._obs = w.observe()

    def iteration(self) -> None:
        """One rollout, one update, and whatever logs, evals and checkpoints come due."""
        # collect
        rollout = self.collect()

        # update
        before = self.algo.updates
        stats = self.algo.update(rollout, self.generators["minibatch"])
        self.add_update_stats(stats, steps=self.algo.updates - before)

        # log, evaluate, checkpoint
        self.log_eval_checkpoint_when_due(self.algo.exploration(self.counters.frames))

    def collect(self) -> Rollout:
        """T batched steps of the learner's stochastic policy, restarting finished episodes as they end."""
        b = self.world.num_envs
        observations: list[Observation] = []
        data: list[dict[str, torch.Tensor]] = []
        rewards, terminated, done = [], [], []
        final_obs: list[Observation] = []
        final_index: list[torch.Tensor] = []
        for t in range(self.rollout_steps):
            obs = self._obs
            assert obs is not None
            actions, stored = self.algo.collect(obs, self.generators["explore"], self.counters.frames)
            result = self.step_world(actions)
            observations.append(obs)
            data.append(stored)
            rewards.append(self.algo.learning_rewards(obs, result))
            terminated.append(result.done & ~result.truncated)
            done.append(result.done)
            if bool(result.truncated.any()):  # keep where the episode ended: the world observes its reset next
                ended = result.truncated.nonzero().reshape(-1)
                final_obs.append(result.obs.map(lambda x, i=ended: x[i]))
                final_index.append(ended + t * b)
            self.after_step(result)
        assert self._obs is not None
        device = self.world.device
        return Rollout(
            obs=_cat(observations),
            data={key: torch.stack([d[key] for d in data]) for key in data[0]},
            rewards=torch.stack(rewards),
            terminated=torch.stack(terminated),
            done=torch.stack(done),
            final_obs=_cat(final_obs) if final_obs else self._obs.map(lambda x: x[:0]),
            final_index=torch.cat(final_index) if final_index else torch.zeros(0, dtype=torch.int64, device=device),
            last_obs=self._obs,
        )

    def exploration_record(self) -> dict[str, Any]:
        return self.algo.exploration(self.counters.frames)


def _cat(observations: list[Observation]) -> Observation:
    """Observations (k_i, N, …) joined along the first axis into (Σk_i, N, …)."""
    fields = observations[0].tensors()
    return Observation(**{name: torch.cat([o.tensors()[name] for o in observations]) for name in fields})
