"""Fixtures shared by the IQN tests."""

import pytest
import torch as th


@pytest.fixture(autouse=True)
def one_thread():
    """Every IQN test runs torch on one thread (and puts the previous setting back)."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
