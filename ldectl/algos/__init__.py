"""Algorithms: the MADDPG family (LDE-MADDPG, GAT-MADDPG, MADDPG) and, later, classical controllers.

``registry.ALGORITHMS`` maps the names used in specs and on the command line
to builders; ``registry.CONTROLLERS`` does the same for non-learning controllers.
"""
