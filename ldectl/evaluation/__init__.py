"""Evaluation: turning per-episode metrics into the numbers a report prints.

``stats`` owns the aggregation (mean, std, bootstrap confidence intervals, paired
comparisons, interquartile means over seeds) and the table of which metric keys
are "higher is better".
"""
