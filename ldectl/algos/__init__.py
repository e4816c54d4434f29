"""Algorithms: the MADDPG family (LDE-MADDPG, GAT-MADDPG, MADDPG), the on-policy learners (MAPPO, IPPO,
TarMAC, COMA: ``mappo``, ``tarmac``, ``coma``, sharing ``onpolicy`` and ``rollout``) and classical controllers.

``registry.ALGORITHMS`` maps the names used in specs and on the command line
to builders; ``registry.CONTROLLERS`` does the same for non-learning controllers.
"""
