"""The thread policy: which source wins, the auto count from other processes' load, the governor, the CLI."""

from __future__ import annotations

import json

import pytest
import torch
from typer.testing import CliRunner

from ldectl.cli.main import app
from ldectl.errors import UsageError
from ldectl.sim.threads import (
    AUTO,
    HEADROOM,
    THREADS_ENV,
    CpuSample,
    ThreadChoice,
    ThreadGovernor,
    choose_threads,
    free_count,
    others_busy,
)

runner = CliRunner()


def never_measured() -> float:
    raise AssertionError("a fixed source must not measure the load")


def test_the_flag_wins_then_our_variable_then_omp_then_slurm():
    env = {THREADS_ENV: "3", "OMP_NUM_THREADS": "5", "SLURM_CPUS_PER_TASK": "2"}
    assert choose_threads(7, environ=env, usable=8, busy=never_measured) == ThreadChoice(7, "--threads", 8)
    assert choose_threads(None, environ=env, usable=8, busy=never_measured) == ThreadChoice(3, THREADS_ENV, 8)
    del env[THREADS_ENV]
    assert choose_threads(None, environ=env, usable=8, busy=never_measured) == ThreadChoice(5, "OMP_NUM_THREADS", 8)
    del env["OMP_NUM_THREADS"]
    assert choose_threads(None, environ=env, usable=8, busy=never_measured) == ThreadChoice(2, "SLURM_CPUS_PER_TASK", 8)
    # a SLURM share larger than the CPUs the process may run on is capped to them
    assert choose_threads(None, environ={"SLURM_CPUS_PER_TASK": "16"}, usable=4, busy=never_measured).count == 4


def test_auto_leaves_the_cores_other_processes_keep_busy():
    assert choose_threads(None, environ={}, usable=2, busy=lambda: 1.0) == ThreadChoice(1, AUTO, 2)
    assert choose_threads(None, environ={}, usable=2, busy=lambda: 0.1).count == 2
    assert choose_threads(None, environ={}, usable=2, busy=lambda: 3.0).count == 1  # never below one
    assert choose_threads(None, environ={}, usable=2, busy=lambda: None).count == 2  # no /proc/stat: all usable CPUs
    # the headroom: a count is taken while at least count − HEADROOM cores are free
    assert free_count(4, 1.0 + HEADROOM) == 3 and free_count(4, 1.0 + HEADROOM + 0.01) == 2
    assert free_count(4, 1.8) == 2 and free_count(8, 0.0) == 8


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_variable_is_a_usage_error(value):
    with pytest.raises(UsageError, match=THREADS_ENV):
        choose_threads(None, environ={THREADS_ENV: value}, usable=2, busy=never_measured)
    with pytest.raises(UsageError, match="--threads"):
        choose_threads(0, environ={}, usable=2, busy=never_measured)


def test_others_busy_takes_the_process_own_time_out():
    # two CPUs for one second at 100 ticks/s: 150 of 200 ticks busy, 0.5 s of them this process's own
    before = CpuSample(busy=1000, total=5000, cpus=2, own_s=10.0, wall_s=100.0)
    after = CpuSample(busy=1150, total=5200, cpus=2, own_s=10.5, wall_s=101.0)
    assert others_busy(before, after) == pytest.approx(1.0)
    assert others_busy(after, after) is None  # no time passed


def test_the_governor_follows_the_load_of_an_auto_choice_only():
    threads = torch.get_num_threads()
    clock = [0.0]
    samples = iter([
        CpuSample(busy=0, total=0, cpus=2, own_s=0.0, wall_s=0.0),
        CpuSample(busy=380, total=400, cpus=2, own_s=2.0, wall_s=2.0),  # 1.9 cores busy, 1.0 our own: another job came
        CpuSample(busy=580, total=600, cpus=2, own_s=3.0, wall_s=3.0),  # still there
        CpuSample(busy=780, total=800, cpus=2, own_s=5.0, wall_s=4.0),  # 2 of 2 cores ours: it left
    ])
    try:
        governor = ThreadGovernor(ThreadChoice(2, AUTO, 2), every_s=1.0, clock=lambda: clock[0], sample=lambda: next(samples))
        assert governor.tick() == 2  # not due yet: no sample read
        clock[0] = 1.0
        assert governor.tick() == 1 and torch.get_num_threads() == 1
        clock[0] = 2.0
        assert governor.tick() == 1
        clock[0] = 3.0
        assert governor.tick() == 2 and torch.get_num_threads() == 2
        fixed = ThreadGovernor(ThreadChoice(2, THREADS_ENV, 2), every_s=0.0, clock=lambda: clock[0], sample=never_measured)
        assert fixed.tick() == 2
    finally:
        torch.set_num_threads(threads)


def test_bench_env_reports_the_count_and_where_it_came_from(monkeypatch):
    threads = torch.get_num_threads()
    monkeypatch.setenv(THREADS_ENV, "1")
    try:
        result = runner.invoke(app, ["bench", "env", "--envs", "4", "--agents", "3", "--steps", "2", "--json"])
        assert result.exit_code == 0, result.output
        payload = json.loads(result.stdout)
        assert payload["threads"] == 1 and payload["threads_source"] == THREADS_ENV
        result = runner.invoke(app, ["bench", "env", "--envs", "4", "--agents", "3", "--steps", "2", "--threads", "1",
                                     "--json"])
        assert json.loads(result.stdout)["threads_source"] == "--threads"
        monkeypatch.setenv(THREADS_ENV, "lots")
        result = runner.invoke(app, ["bench", "env", "--envs", "4", "--steps", "2"])
        assert result.exit_code == 2
        assert result.stderr.startswith(f"Error: {THREADS_ENV}='lots': environment: ")
    finally:
        torch.set_num_threads(threads)


def test_the_allocator_keeps_freed_memory_once_per_process():
    import platform

    from ldectl.sim.allocator import keep_freed_memory

    first = keep_freed_memory()
    assert keep_freed_memory() is first  # applied once, the answer remembered
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert first is True
