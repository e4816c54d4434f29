"""Running a sweep: cells to jobs, jobs to runs in one registry, locally or on SLURM.

- ``jobs``: the unit an executor runs, :class:`~ldectl.sweep.jobs.CellJob`
  (one run: its spec, run key and evaluation plan; cells whose experiments
  are identical share one), and :func:`~ldectl.sweep.jobs.run_job`, what a
  worker does with it: lock the run, train or resume it, then fly the
  evaluations not yet stored;
- ``state``: what the registry (and the SLURM queue) says about each cell;
- ``local`` and ``slurm``: the two executors;
- ``runner``: ``ldectl sweep run`` and ``ldectl sweep status``;
- ``results``: what ``ldectl report`` draws, gathered from the registry.

Cells and labels come from :mod:`ldectl.specs.cells`. Many workers share
one registry: each writes only inside its own run folder, and holds the
run's worker lock while it does.
"""
