"""The bounds that keep every spec that validates runnable (all ours).

A spec that passes ``ldectl validate`` must also train and evaluate: no
episode length that overflows an integer, no batch whose tensors would take
more memory than a workstation has. Each bound below is checked by the spec
models (a field's range, or :func:`ldectl.specs.checks.check_batch` where the
size depends on several fields together) and reported at validate time with
exit 3, before anything is allocated. The values are generous: the paper's
settings use a small fraction of each.
"""

from __future__ import annotations

MIN_DT = 1e-4
"""Shortest time step, seconds (the paper's is 0.1 s)."""

MAX_EPISODE_STEPS = 100_000
"""Most steps in one episode, t_max / dt (the paper's 40 s at 0.1 s is 400)."""

MAX_SPEED = 1_000.0
"""Highest speed limit v_max, m/s (the paper's drones fly 10 m/s)."""

MAX_BATCH = 65_536
"""Most environments stepped as one batch: ``training.num_envs``, ``training.eval_episodes``, ``eval --episodes``."""

MAX_LAYER_WIDTH = 8_192
"""Widest hidden layer or embedding of a network (the paper's widest is 256)."""

MAX_LAYERS = 16
"""Most hidden layers of one MLP."""

MAX_MINIBATCH = 65_536
"""Largest update minibatch, transitions (the paper's is 512)."""

MAX_WORLD_CELLS = 2**26
"""Most B·N·(N + M + 1) of one batched world: its pairwise tables (drone–drone, drone–obstacle) grow so."""

MAX_TAPE_BYTES = 4 * 2**30
"""Most bytes of a training world's action tape, B·T·N·A float32 (T = episode steps)."""

MAX_TRAJECTORY_BYTES = 4 * 2**30
"""Most bytes of the trajectories ``eval --save-trajectories`` records, (T + 1)·B·(6N + 3M + 1) float32 and 2N flags."""

SEEDS_PER_EXPERIMENT = 2**32
"""Training episode seeds one experiment seed owns: episode k of seed s is train_seed_offset + s·2^32 + k."""

SEED_MAX = (1 << 63) - 1
"""Largest episode seed: the simulator's seeds are non-negative int64."""

MAX_SPEC_NODES = 100_000
"""Most values (scalars, lists, mappings, counted after YAML aliases are expanded) in one spec file."""
