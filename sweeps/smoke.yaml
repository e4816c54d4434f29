# A tiny sweep for tests and a first try: two learners x two seeds, a reward
# ablation and a swarm-size generalisation, each cell a few hundred frames on
# a small inline scenario. `ldectl sweep run sweeps/smoke.yaml` finishes in
# about a minute on two cores; `ldectl report sweeps/smoke.yaml --out report/`
# draws every figure of the paper's report from it.
spec_version: 1
kind: sweep
name: smoke
description: "Tiny version of the paper's sweep, for tests and first tries."

base:
  scenario:
    name: tiny
    goal: [12.0, 12.0, 6.0]
    airspace: {low: [-30.0, -30.0, 0.0], high: [50.0, 50.0, 30.0]}
    episode: {t_max: 3.0}
    obstacles:
      - position: [7.0, 7.0, 4.0]
        radius: 1.5
  formation: diamond-9
  algorithm: {kind: lde-maddpg, batch_size: 32, buffer_size: 2000, actor_hidden: [32], critic_hidden: [32], embed_dim: 16,
              gat_layers: 1, gat_heads: 1}
  budget: {steps: 480}
  training: {num_envs: 8, warmup_steps: 48, updates_per_step: 0.5, eval_every: 160, eval_episodes: 4,
             checkpoint_every: 160, log_every: 80}
  device: cpu

grids:
  comparison:
    role: comparison
    axes:
      algorithm: [lde-maddpg, maddpg]
      seed: [0, 1]
    evaluate:
      - {episodes: 8}
      - {random: 4}
  ablation:
    role: ablation
    axes:
      reward: [A, E]
    evaluate:
      - {episodes: 8}
  generalisation:
    role: generalisation
    axes:
      seed: [0]
    set: {algorithm.embed_dim: 8}
    evaluate:
      - {formation: [own, rectangle-12, grid-25, grid-40], episodes: 4}

resources:
  cpus: 1
  mem_gb: 2
  time_min: 10
