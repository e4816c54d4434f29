"""TarMAC (Das et al., ICML 2019) trained by the MAPPO update and critic, so MAPPO against TarMAC isolates
communication.

The actor is MAPPO's with :class:`~ldectl.nn.comm.TargetedComm` between the
encoder and the MLP: ``comm_rounds`` rounds (2) of targeted soft attention,
signature and query ``comm_key_dim`` (16), value ``comm_value_dim`` (32), among
the drones of one environment only, optionally within ``comm_radius``. Every
drone's action thus depends on its environment's other drones, which the
policy's forward sees because it takes the whole (B, N, …) observation; an
evaluation on another N exchanges messages among those N drones.

Departures from the original, each because this project trains every
learner in one shared loop:
- Feed-forward agents: the paper's agents are recurrent (GRU 128) and MG's
  baseline an LSTM; here each round updates h ← tanh(z + F h + C c), MG's
  non-recurrent update, and the drone's observation (velocities of its
  neighbours included) carries its state. The rollouts and minibatches of
  the shared loop hold single steps, not sequences.
- Trainer: the paper (and MG) train with REINFORCE/A2C and a value baseline
  on RMSprop 7e-4; here the MAPPO loop does (clipped surrogate, GAE, value
  normalisation, Adam 5e-4), as xuance plugs TarMAC into its PPO learner.
- Critic: MAPPO's centralised value, not a value head on the messages.
"""

from __future__ import annotations

from ldectl.algos.mappo import build_gaussian_policy, build_ppo

build_tarmac = build_ppo
"""The TarMAC learner: :func:`~ldectl.algos.mappo.build_ppo` of a ``TarmacSpec`` (its actor exchanges messages)."""

build_tarmac_policy = build_gaussian_policy
"""A fresh TarMAC actor for an evaluation to load a checkpoint into."""
