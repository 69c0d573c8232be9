"""Small tabular problems run on one torch thread and leave the caller's setting as found
(neural_samm.samdp.threads; issue 15, item 3). Timings are in benchmarks/threads.py."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest
import torch

from neural_samm.adversaries import make_adversary
from neural_samm.rl import best_response
from neural_samm.samdp import paper_grid
from neural_samm.samdp.operators import DENSE_MAX_STATES
from neural_samm.samdp.threads import single_threaded, small_problem_single_threaded


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_single_threaded_restores_on_return_and_on_error(two_threads):
    with single_threaded():
        assert torch.get_num_threads() == 1
        with single_threaded():  # nested: still one, and the outer block restores
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), single_threaded():
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


def test_overlapping_blocks_in_two_python_threads_restore_the_setting(two_threads):
    # A enters, B enters, A leaves (B still inside: still one thread), B leaves: restored.
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def a():
        with single_threaded():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def b():
        a_in.wait(5)
        with single_threaded():
            b_in.set()
            a_out.wait(5)
            seen["after_a_left"] = torch.get_num_threads()

    threads = [threading.Thread(target=a), threading.Thread(target=b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen == {"after_a_left": 1}
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("states, device, inside", [
    (DENSE_MAX_STATES, "cpu", 1),
    (DENSE_MAX_STATES + 1, "cpu", 2),   # large problems keep the caller's threads
    (25, "meta", 2),                   # only CPU problems
])
def test_the_decorator_applies_to_small_cpu_problems_only(two_threads, states, device, inside):
    @small_problem_single_threaded
    def solver(samdp):
        return torch.get_num_threads()

    fake = SimpleNamespace(num_states=states, device=torch.device(device))
    assert solver(fake) == inside
    assert torch.get_num_threads() == 2


def test_best_response_is_the_same_at_two_threads_and_leaves_them(two_threads):
    grid = paper_grid()
    samdp = grid.build()
    nu = make_adversary("uniform", grid=grid).attack(samdp)
    reward = torch.linspace(-1, 1, samdp.num_states, dtype=torch.float64)
    at_two = best_response(samdp, reward, nu, reward_on="believed", steps=30)
    assert torch.get_num_threads() == 2
    torch.set_num_threads(1)
    at_one = best_response(samdp, reward, nu, reward_on="believed", steps=30)
    assert torch.equal(at_two.policy, at_one.policy)
    assert at_two.value == at_one.value


def test_best_response_runs_its_objective_on_one_thread(two_threads, monkeypatch):
    from neural_samm.rl import policy_gradient

    seen = set()
    original = policy_gradient.ObservationObjective.__call__

    def spy(self, theta):
        seen.add(torch.get_num_threads())
        return original(self, theta)

    monkeypatch.setattr(policy_gradient.ObservationObjective, "__call__", spy)
    grid = paper_grid()
    samdp = grid.build()
    nu = make_adversary("uniform", grid=grid).attack(samdp)
    best_response(samdp, torch.ones(samdp.num_states, dtype=torch.float64), nu, steps=3)
    assert seen == {1}
    assert torch.get_num_threads() == 2
