"""The speed limit of a commanded velocity (docs/task.md#drones): the one law the world, the learners and the controllers apply.

The world limits every command before it integrates; a learner limits its
noisy commands the same way, so the replay holds what the drones flew; a
classical controller limits its sum of pushes. All three call
:func:`limit_command` or :func:`limit_speed`, so they cannot drift apart.
"""

from __future__ import annotations

from typing import Literal

import torch


def limit_speed(velocity: torch.Tensor, v_max: float) -> torch.Tensor:
    """Velocities ``(..., D)`` scaled down to a norm of at most ``v_max``, direction kept (the ``ball`` space)."""
    speed = torch.linalg.vector_norm(velocity, dim=-1, keepdim=True)
    return velocity * (v_max / speed.clamp_min(v_max))


def limit_command(actions: torch.Tensor, action_space: Literal["ball", "box"], v_max: float, v_min: float) -> torch.Tensor:
    """Commanded velocities ``(..., D)`` in m/s after the action space's limit.

    ``ball``: the norm is clipped to ``v_max`` (:func:`limit_speed`); ``box``:
    each axis is clamped to [``v_min``, ``v_max``] (paper eq. 19).
    """
    if action_space == "box":
        return actions.clamp(v_min, v_max)
    return limit_speed(actions, v_max)
