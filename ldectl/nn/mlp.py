"""The one multilayer-perceptron builder every network here uses."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn

from ldectl.nn.stacked import Dense


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, *, activate_output: bool = False) -> nn.Sequential:
    """Linear layers ``in_dim → hidden… → out_dim`` with ReLU between them (:class:`Dense`, so it also runs stacked).

    The output layer is linear unless ``activate_output`` (then a ReLU follows it too).
    """
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [Dense(width, h), nn.ReLU()]
        width = h
    layers.append(Dense(width, out_dim))
    if activate_output:
        layers.append(nn.ReLU())
    return nn.Sequential(*layers)
