"""Neural networks: observation encoders, the shared actors, critics (the MADDPG family's and the on-policy
learners').

- :mod:`ldectl.nn.encoders`: ``GATEncoder`` (graph attention over the
  neighbourhood, obstacle attention pooling, self MLP; docs/learners.md#lde-maddpg) and
  ``MLPEncoder`` (the padded flat observation of plain MADDPG, docs/learners.md).
- :mod:`ldectl.nn.actor`: ``ActionSpace`` (ball/box maths), ``Actor`` and
  ``Policy`` (encoder + actor: what an evaluation checkpoint restores).
- :mod:`ldectl.nn.critics`: ``SetCritic`` and ``ConcatCritic`` (global),
  ``LocalCritic``.
- :mod:`ldectl.nn.policy_heads`: the on-policy learners' stochastic policies
  (squashed Gaussian, categorical over the discrete velocity set).
- :mod:`ldectl.nn.comm`: TarMAC's targeted messages within one environment.
- :mod:`ldectl.nn.values`: centralised and local values, COMA's
  counterfactual critic, the value normaliser.

Every module takes batched tensors with a leading environment dimension B and
a drone dimension N; shapes are given in each docstring.
"""

from ldectl.nn.actor import ActionSpace, Actor, Policy
from ldectl.nn.critics import ConcatCritic, LocalCritic, SetCritic
from ldectl.nn.encoders import GATEncoder, GraphAttentionLayer, MLPEncoder, NeighbourGAT, ObstacleEncoder, SelfEncoder
from ldectl.nn.mlp import mlp

__all__ = [
    "ActionSpace",
    "Actor",
    "ConcatCritic",
    "GATEncoder",
    "GraphAttentionLayer",
    "LocalCritic",
    "MLPEncoder",
    "NeighbourGAT",
    "ObstacleEncoder",
    "Policy",
    "SelfEncoder",
    "SetCritic",
    "mlp",
]
