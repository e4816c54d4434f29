"""ldectl: multi-agent reinforcement learning experiments on drone swarms."""

__version__ = "0.1.0"
