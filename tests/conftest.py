"""Fixtures shared by the test modules."""

from __future__ import annotations

import os

import pytest
import torch

from ldectl.sim.threads import THREADS_ENV


@pytest.fixture(autouse=True, scope="session")
def commands_use_one_thread():
    """Commands run in-process take their thread count from the environment (``--threads`` aside):
    one thread, as the ``one_thread`` fixture gives library calls, unless the caller set another."""
    patch = pytest.MonkeyPatch()
    patch.setenv(THREADS_ENV, os.environ.get(THREADS_ENV, "1"))
    yield
    patch.undo()


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread: these tensors are tiny, so it is faster, immune to a busy machine's
    oversubscription, and keeps results independent of the core count. Modules opt in with
    ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
