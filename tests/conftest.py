"""Shared pytest setup: single-threaded torch (the test machine has 2 cores)."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    torch.set_num_threads(1)
    yield
