"""How many intra-op threads torch may use: the one thread policy of every command that computes.

Torch starts as many intra-op threads as the machine has cores. On a machine
shared with other jobs that is the worst choice there is: every small
operation is a parallel region whose threads must all run before it ends, so
one thread that waits for a core held by another process stalls the whole
step (a 1024×10 world step measured 4 ms on one thread and over 100 ms on
two threads beside one busy process). The policy below picks the count from
what the process may use, first match wins:

1. ``--threads N`` on the command line;
2. ``LDECTL_THREADS`` (:data:`THREADS_ENV`) in the environment;
3. ``OMP_NUM_THREADS``, the variable torch itself honours;
4. ``SLURM_CPUS_PER_TASK``, the share a SLURM job was given;
5. ``auto``: the CPUs the process may run on (its affinity mask, capped by a
   cgroup CPU quota) minus the cores other processes keep busy, measured
   over :data:`SAMPLE_S` seconds from ``/proc/stat``, with :data:`HEADROOM`
   of a core to spare, and never below one.

A count from 1–4 is fixed for the process. An ``auto`` count is re-measured
while a training run goes on (:class:`ThreadGovernor`, every
:data:`REFRESH_S` seconds), so a run that started on an idle machine drops to
fewer threads when other jobs arrive and takes them back when they leave.
Float results may depend on the thread count (parallel reductions split
their sums), so a run records the count it started with; pin it for
bit-identical reruns. :func:`prepare_process` applies the policy and the
allocator settings of :mod:`ldectl.sim.allocator` in one call.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from ldectl.errors import UsageError
from ldectl.sim.allocator import keep_freed_memory

logger = logging.getLogger(__name__)

THREADS_ENV = "LDECTL_THREADS"
SAMPLE_S = 0.2  # seconds of /proc/stat the auto policy measures at start-up (ours)
HEADROOM = 0.25  # cores: a count is taken when at least count − HEADROOM cores are free (ours)
REFRESH_S = 10.0  # seconds between re-measurements of an auto count during training (ours)
AUTO = "auto"
_FIXED_SOURCES = ("--threads", THREADS_ENV, "OMP_NUM_THREADS", "SLURM_CPUS_PER_TASK")
_CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")
_PROC_STAT = Path("/proc/stat")


@dataclass(frozen=True)
class ThreadChoice:
    """The intra-op thread count a process uses, where it came from, and the CPUs it may use.

    ``source`` is ``--threads``, ``LDECTL_THREADS``, ``OMP_NUM_THREADS``,
    ``SLURM_CPUS_PER_TASK`` or ``auto``; ``usable`` the CPUs of the affinity
    mask (capped by a cgroup quota).
    """

    count: int
    source: str
    usable: int

    @property
    def is_auto(self) -> bool:
        return self.source == AUTO

    def to_json(self) -> dict[str, int | str]:
        return {"count": self.count, "source": self.source, "usable": self.usable}


def usable_cpus() -> int:
    """CPUs this process may run on: its affinity mask, capped by a cgroup v2 CPU quota when one is set."""
    try:
        count = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        count = os.cpu_count() or 1
    try:
        quota, period = _CGROUP_CPU_MAX.read_text().split()[:2]
        if quota != "max":
            count = min(count, max(1, math.floor(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, count)


def _affinity() -> set[int] | None:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


@dataclass(frozen=True)
class CpuSample:
    """Busy and total jiffies of the CPUs this process may use (``/proc/stat``), and the process's own CPU seconds."""

    busy: int
    total: int
    cpus: int
    own_s: float
    wall_s: float


def cpu_sample() -> CpuSample | None:
    """One reading of ``/proc/stat`` over the CPUs of the affinity mask; None where there is none."""
    try:
        lines = _PROC_STAT.read_text().splitlines()
    except OSError:
        return None
    allowed = _affinity()
    busy = total = cpus = 0
    for line in lines:
        name, _, rest = line.partition(" ")
        if not name.startswith("cpu") or name == "cpu":
            continue
        try:
            index = int(name[3:])
            # user nice system idle iowait irq softirq steal (guest time is already inside user)
            fields = [int(x) for x in rest.split()[:8]]
        except ValueError:
            continue
        if allowed is not None and index not in allowed:
            continue
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
        total += sum(fields)
        busy += sum(fields) - idle
        cpus += 1
    if cpus == 0 or total == 0:
        return None
    times = os.times()
    return CpuSample(busy=busy, total=total, cpus=cpus, own_s=times.user + times.system, wall_s=time.monotonic())


def others_busy(before: CpuSample, after: CpuSample) -> float | None:
    """Cores that other processes kept busy between two samples (this process's own CPU time taken out)."""
    d_total = after.total - before.total
    d_wall = after.wall_s - before.wall_s
    if d_total <= 0 or d_wall <= 0 or after.cpus != before.cpus:
        return None
    busy_cores = after.cpus * (after.busy - before.busy) / d_total
    own_cores = (after.own_s - before.own_s) / d_wall
    return max(0.0, busy_cores - own_cores)


def measure_others_busy(seconds: float = SAMPLE_S, sleep: Callable[[float], None] = time.sleep) -> float | None:
    """Cores other processes keep busy now, measured over ``seconds``; None where ``/proc/stat`` is missing."""
    before = cpu_sample()
    if before is None:
        return None
    sleep(seconds)
    after = cpu_sample()
    return others_busy(before, after) if after is not None else None


def free_count(usable: int, busy: float | None) -> int:
    """The auto count: ``usable`` CPUs minus ``busy`` cores of others, with :data:`HEADROOM` to spare, at least 1."""
    if busy is None:
        return usable
    return max(1, min(usable, math.floor(usable - busy + HEADROOM)))


def _parse_count(value: str, name: str) -> int:
    try:
        count = int(value.strip())
    except ValueError:
        count = 0
    if count < 1:
        raise UsageError(f"{name}={value!r}", "environment", f"set {name} to a positive whole number of threads, or unset it")
    return count


def choose_threads(
    requested: int | None = None,
    *,
    environ: Mapping[str, str] | None = None,
    usable: int | None = None,
    busy: Callable[[], float | None] = measure_others_busy,
) -> ThreadChoice:
    """The thread count of the policy above; ``busy`` measures other processes' load (only for ``auto``).

    Raises:
        UsageError: ``requested`` below 1, or a variable of the list that is not a positive integer.
    """
    env = os.environ if environ is None else environ
    cpus = usable if usable is not None else usable_cpus()
    if requested is not None:
        if requested < 1:
            raise UsageError(f"--threads {requested}", "command line", "give a positive number of threads")
        return ThreadChoice(requested, "--threads", cpus)
    for name in _FIXED_SOURCES[1:]:
        value = env.get(name)
        if value is not None and value.strip():
            count = _parse_count(value, name)
            if name == "SLURM_CPUS_PER_TASK":
                count = min(count, cpus)
            return ThreadChoice(count, name, cpus)
    return ThreadChoice(free_count(cpus, busy()), AUTO, cpus)


def apply_threads(requested: int | None = None) -> ThreadChoice:
    """Choose the count (:func:`choose_threads`) and give it to torch; returns the choice."""
    choice = choose_threads(requested)
    if torch.get_num_threads() != choice.count:
        torch.set_num_threads(choice.count)
    return choice


def prepare_process(requested: int | None = None) -> ThreadChoice:
    """Set up a process that computes: the thread count (:func:`apply_threads`) and the allocator
    (:func:`ldectl.sim.allocator.keep_freed_memory`). Every command that trains, evaluates or benchmarks calls it first."""
    choice = apply_threads(requested)
    keep_freed_memory()
    return choice


def current_choice() -> ThreadChoice:
    """What torch uses now, as a choice whose source says so (for library callers that set nothing)."""
    return ThreadChoice(torch.get_num_threads(), "torch", usable_cpus())


class ThreadGovernor:
    """Re-measures an ``auto`` thread count while a run goes on and gives torch the new count.

    :meth:`tick` is cheap (a clock read) until :data:`REFRESH_S` seconds have
    passed; then it reads ``/proc/stat`` once, takes this process's own CPU time out,
    and sets the count the load since the last reading allows. A fixed choice is
    never changed.
    """

    def __init__(self, choice: ThreadChoice, *, every_s: float = REFRESH_S, clock: Callable[[], float] = time.monotonic,
                 sample: Callable[[], CpuSample | None] = cpu_sample) -> None:
        self.choice = choice
        self.every_s = every_s
        self.clock = clock
        self.sample = sample
        self._last = sample() if choice.is_auto else None
        self._due = clock() + every_s
        self.count = choice.count

    def tick(self) -> int:
        """The count in force after this check (changed only for an auto choice, at most every ``every_s``)."""
        if self._last is None or self.clock() < self._due:
            return self.count
        now = self.sample()
        self._due = self.clock() + self.every_s
        if now is None:
            return self.count
        busy = others_busy(self._last, now)
        self._last = now
        count = free_count(self.choice.usable, busy)
        if count != self.count:
            logger.info("other processes keep %.2f cores busy: %d intra-op threads instead of %d", busy or 0.0,
                        count, self.count)
            torch.set_num_threads(count)
            self.count = count
        return self.count
