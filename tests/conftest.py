"""Shared pytest setup: single-threaded torch (the test machine has 2 cores), and every test
runs from the repository root, wherever pytest is started (tests and the shipped configs
name ``models/...`` and ``configs/...`` relative to it, e.g. ``demos.source``)."""

import os
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True, scope="session")
def _at_the_repository_root():
    before = Path.cwd()
    os.chdir(ROOT)
    try:
        yield
    finally:
        os.chdir(before)


@pytest.fixture(autouse=True)
def _single_thread():
    torch.set_num_threads(1)
    yield
