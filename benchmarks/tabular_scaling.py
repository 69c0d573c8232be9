"""Scaling of the exact tabular solvers on random grids, 5^2 to 1000^2 states.

What it measures, for each grid size n (S = n^2 states, A = 4 actions; slip 0.1 so M = 4
outcomes per (s, a); perturbation radius 1 so J = 5 entries of B(s); gamma 0.9):

- ``build``: ``random_grid(n, n, n_danger=3, seed=0, slip=0.1, ...)`` then ``.build()``.
- ``policy_evaluation``: one ``neural_samm.samdp.policy_evaluation`` of a random stochastic
  observation policy ``[S, 4]`` under the uniform adversary's kernel
  (``RandomAdversary().attack(samdp)``), with a random ``[S]`` float64 reward.
- ``optimal_adversary_vi``: one ``solve_optimal_adversary(..., solver="value_iteration")``.
- ``optimal_adversary_auto``: the same with ``solver="auto"``, only for the sizes where it
  picks policy iteration (S <= ``POLICY_ITERATION_MAX_STATES``).
- ``rso_step``: the work of one step of the Danskin ascent of ``neural_samm.rl.rso`` (its
  ``objective``): optimal adversary (default solver, as RSO calls it), occupancy of the
  effective policy, Q values, the observation gradient and the ascent direction. The
  ``LinearModel`` is built once outside the timed step, as ``rso_optimize`` does; its build
  time is reported separately.

Memory bandwidth: each worker first times a STREAM-style triad (``a = b + s c`` in float64)
in its own process, and each sweep-based record gets ``compulsory_bytes`` (the least its
sweeps must move), ``bandwidth_gb_per_s`` and ``bandwidth_fraction`` (that over the triad;
issue 15's target for the optimal adversary at 10^6 states: >= 0.25); see
``traffic_definition`` in the output. From ``FUSED_MIN_STATES`` states the sweeps are
compiled (:mod:`neural_samm.samdp.fused`; ``fused_sweeps`` in each record); the warm-up run
is then on the same grid (a loop is compiled per size) and pays the compilation, and
``warmup_seconds`` says how long it took: what the first such solve in a process costs.
``NEURAL_SAMM_FUSED=0`` measures the eager sweeps.

Time is wall time (``time.perf_counter``), best of ``--repeats`` runs (one run for grids of
more than ``--single-run-states`` states), after an untimed warm-up run on a small grid
that takes the same code paths; the CPU time and minor page faults of that run come with
it (wall time suffers when other processes share the machine; the load averages are
recorded). Memory is the peak resident-set growth of the measured call, read from the
kernel in a fresh worker process per (size, measurement); see ``memory_method`` in the
output. Throughput is S * A * J * iterations / seconds (``throughput_definition``).
The whole default run takes about 10 minutes on 2 CPU cores, most of it the 1000^2 grid.

Run (prints one JSON object on stdout, progress on stderr)::

    .venv/bin/python benchmarks/tabular_scaling.py
    .venv/bin/python benchmarks/tabular_scaling.py --sizes 5,32 --repeats 5 --out bench.json
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import torch

from neural_samm.adversaries import RandomAdversary, solve_optimal_adversary
from neural_samm.adversaries.optimal import POLICY_ITERATION_MAX_STATES
from neural_samm.rl.linear import DENSE_MAX_STATES, LinearModel, observation_gradient
from neural_samm.rl.policy_gradient import ascent_direction
from neural_samm.samdp import effective_reward, policy_evaluation, random_grid
from neural_samm.samdp.fused import FUSED_MIN_STATES, fused_enabled

MEASUREMENTS = ("build", "policy_evaluation", "optimal_adversary_vi", "optimal_adversary_auto",
                "rso_step")
GRID = dict(n_danger=3, seed=0, slip=0.1, perturb_radius=1, gamma=0.9)
MIB = 2**20

THROUGHPUT_DEFINITION = (
    "S * A * J * iterations / seconds, with S states, A = 4 actions, J = perturb_set.shape[1] "
    "(5 for radius 1, padding included) and iterations = the backups the result object "
    "reports: PolicyValues.iterations for policy_evaluation, OptimalAdversaryResult."
    "sweeps for optimal_adversary_vi and for rso_step (every sweep over the states of the "
    "modified policy iteration: the full backups of Eq. 6, reported as full_backups, plus "
    "the cheaper evaluation sweeps with the adversary held fixed; each counted as one "
    "S * A * J pass) "
    "(whose seconds also include the occupancy solve and the gradient, whose iterations the "
    "library does not report). It is null where the iterations are policy-iteration rounds "
    "(each a dense O(S^3) solve, not a backup). It is a normalised rate for comparing sizes, "
    "not a count of flops: a policy-evaluation backup touches S * A * M entries, an "
    "optimal-adversary backup S * A * M + S * J * A."
)


TRAFFIC_DEFINITION = (
    "compulsory_bytes: what the sweeps must move at least, in float64 / int64 (8 bytes): "
    "per policy-evaluation backup (and per evaluation sweep of the optimal adversary) the "
    "successor weights and indices [S, K] once each, the reward [S], V read [S] and written "
    "[S]; per full optimal-adversary backup W [S, J, K], the indices [S, K], the penalised "
    "reward [S, J] and V read and written (K = the successors per state, samdp.successors()). "
    "bandwidth_gb_per_s = compulsory_bytes / seconds; bandwidth_fraction = that over the "
    "STREAM-style triad (a = b + s c on three float64 arrays of 2^25 entries, 24 bytes per "
    "entry counted, best of 5) the worker measured just before, in the same process and on "
    "the same thread count."
)


def triad_gb_per_s(n: int = 1 << 25, repeats: int = 5) -> float:
    """A STREAM-style triad ``a = b + s * c`` (float64), in GB/s (3 x 8 bytes per entry)."""
    b, c = torch.rand(n, dtype=torch.float64), torch.rand(n, dtype=torch.float64)
    a = torch.empty_like(b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.add(b, c, alpha=3.0, out=a)
        best = min(best, time.perf_counter() - t)
    return 24 * n / best / 1e9


def compulsory_bytes(samdp, what: str, iterations: int, full_backups: int | None) -> int | None:
    """Least bytes the sweeps of a measurement move (TRAFFIC_DEFINITION); None where the
    iterations are not sweeps."""
    S, J = samdp.num_states, samdp.perturb_set.shape[1]
    K = samdp.successors()[0].shape[1]
    sweep = 8 * (2 * S * K + 3 * S)
    if what == "policy_evaluation":
        return iterations * sweep
    if full_backups is None:
        return None
    full = 8 * (S * J * K + S * K + S * J + 2 * S)
    return full_backups * full + (iterations - full_backups) * sweep


# ---------------------------------------------------------------------------- memory
def _proc_status_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _release_free_heap() -> None:
    """Hand freed malloc memory back to the OS (glibc), so the baseline holds no free heap
    that the measured call could reuse without its RSS growing."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False if the kernel refuses."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class PeakRSS:
    """Peak RSS growth of a block, in MiB.

    Exact when the kernel lets the process reset its high-water mark (VmHWM, via
    ``/proc/self/clear_refs``); otherwise a thread samples VmRSS every millisecond (which
    can miss peaks shorter than that).
    """

    def __enter__(self) -> PeakRSS:
        gc.collect()
        _release_free_heap()
        self.baseline_kib = _proc_status_kib("VmRSS")
        self.exact = _reset_peak_rss()
        if not self.exact:
            self._peak, self._stop = self.baseline_kib, threading.Event()
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.is_set():
            self._peak = max(self._peak, _proc_status_kib("VmRSS"))
            time.sleep(0.001)

    def __exit__(self, *exc) -> None:
        if self.exact:
            self.peak_kib = _proc_status_kib("VmHWM")
        else:
            self._stop.set()
            self._thread.join()
            self.peak_kib = max(self._peak, _proc_status_kib("VmRSS"))

    @property
    def delta_mib(self) -> float:
        return (self.peak_kib - self.baseline_kib) / 1024

    @property
    def method(self) -> str:
        return "VmHWM reset via clear_refs" if self.exact else "VmRSS sampled every 1 ms"


MEMORY_METHOD = (
    "Each (size, measurement) runs in a fresh worker process. After building the grid and "
    "the inputs, the worker calls gc.collect() and glibc malloc_trim(0), reads VmRSS from "
    "/proc/self/status as a baseline, resets the kernel's peak-RSS mark (writes 5 to "
    "/proc/self/clear_refs), runs the measured call once and reads VmHWM: "
    "peak_rss_delta_mib = VmHWM - baseline, the exact peak of resident memory the call "
    "added (torch's CPU allocator returns large blocks to the OS, so this covers its "
    "temporaries; it excludes the inputs, which sit in the baseline). If clear_refs is "
    "refused, a thread samples VmRSS every 1 ms instead (the per-record 'memory' field says "
    "which). For 'build' the baseline is taken before building. Before measuring, each "
    "worker runs the same measurement once on the smallest grid that takes the same code "
    "paths, so one-off costs (lazy initialisation, shared-library pages faulted in) are not "
    "counted."
)


# ---------------------------------------------------------------------------- workload
def make_grid(n: int):
    """The grid spec of size n x n (see ``GRID``)."""
    return random_grid(n, n, GRID["n_danger"], GRID["seed"], slip=GRID["slip"],
                       perturb_radius=GRID["perturb_radius"], gamma=GRID["gamma"])


def random_inputs(S: int, A: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """A random stochastic observation policy ``[S, A]`` (rows softmax of N(0, 1) logits)
    and a random reward ``[S]`` uniform in [0, 1), both float64."""
    gen = torch.Generator().manual_seed(seed)
    logits = torch.randn(S, A, generator=gen, dtype=torch.float64)
    reward = torch.rand(S, generator=gen, dtype=torch.float64)
    return torch.softmax(logits, 1), reward


def rso_step(samdp, model: LinearModel, theta: torch.Tensor, reward: torch.Tensor,
             phases: dict[str, float]):
    """One Danskin objective evaluation of ``neural_samm.rl.rso`` (reward_on="true_state"),
    from the library pieces; fills ``phases`` with the seconds of each part."""
    t0 = time.perf_counter()
    pi = torch.softmax(theta, 1)
    adv = solve_optimal_adversary(samdp, pi, reward, reward_on="true_state")
    t1 = time.perf_counter()
    kernel = adv.sparse
    r = effective_reward(samdp, reward, kernel, "true_state")
    d = model.occupancy(kernel.believe(pi))
    t2 = time.perf_counter()
    grad, d_obs = observation_gradient(kernel, d, model.q_values(adv.values, r))
    direction = ascent_direction(pi, grad, d_obs)
    t3 = time.perf_counter()
    phases.update(optimal_adversary=t1 - t0, occupancy=t2 - t1, gradient=t3 - t2)
    return adv, direction


def _run_once(fn: Callable[[], object]) -> tuple[object, dict[str, float]]:
    """Call ``fn``; return its result and its wall time, CPU time and minor page faults."""
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    cpu, wall = time.process_time(), time.perf_counter()
    out = fn()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    return out, {"wall": wall, "cpu": cpu, "minor_faults": faults}


def timed(fn: Callable[[], object], repeats: int
          ) -> tuple[object, list[dict[str, float]], PeakRSS]:
    """Run ``fn`` ``repeats`` times; memory is measured on the first run."""
    with PeakRSS() as mem:
        out, run = _run_once(fn)
    runs = [run]
    for _ in range(repeats - 1):
        del out
        out, run = _run_once(fn)
        runs.append(run)
    return out, runs, mem


def regime(S: int) -> tuple[bool, bool, bool]:
    """Which code paths the library takes at S states (policy iteration, dense LinearModel,
    compiled sweeps)."""
    return (S <= POLICY_ITERATION_MAX_STATES, S <= DENSE_MAX_STATES,
            fused_enabled(S, torch.device("cpu")))


def warmup_side(n: int) -> int:
    """The smallest grid side that takes the same code paths as n (for the warm-up run); n
    itself where the sweeps are compiled (a loop is compiled per problem size)."""
    if regime(n * n)[2]:
        return n
    return next(m for m in range(3, n + 1) if regime(m * m) == regime(n * n))


def run_measurement(n: int, what: str, repeats: int, *, warmup: bool = True) -> dict:
    """Measure one thing on one grid size (called inside a fresh worker process).

    With ``warmup``, the same measurement first runs once, untimed, on the smallest grid
    that takes the same code paths, so that one-off costs (torch's lazy initialisation,
    library pages faulted into RSS) count neither in the time nor in the memory.
    """
    S = n * n
    rec: dict = {"n": n, "states": S, "measurement": what, "repeats": repeats,
                 "fused_sweeps": regime(S)[2]}
    if warmup:
        t = time.perf_counter()
        run_measurement(warmup_side(n), what, 1, warmup=False)
        # with compiled sweeps this includes compiling them (or loading them from
        # Inductor's disk cache): what a process's first large solve pays once
        rec["warmup_seconds"] = round(time.perf_counter() - t, 3)
        rec["warmup_side"] = warmup_side(n)
    if what != "build" and warmup:
        rec["triad_gb_per_s"] = round(triad_gb_per_s(), 2)
    if what == "build":
        _, runs, mem = timed(lambda: make_grid(n).build(), repeats)
        return _finish(rec, runs, mem)

    t = time.perf_counter()
    samdp = make_grid(n).build()
    rec["build_seconds"] = time.perf_counter() - t
    A, M, J = samdp.num_actions, samdp.next_state.shape[2], samdp.perturb_set.shape[1]
    rec.update(actions=A, outcomes_M=M, perturb_J=J)
    policy, reward = random_inputs(S, A)

    if what == "policy_evaluation":
        kernel = RandomAdversary().attack(samdp)
        out, runs, mem = timed(lambda: policy_evaluation(samdp, policy, reward, kernel),
                                repeats)
        rec.update(iterations=out.iterations, iterations_kind="Bellman backups",
                   value=out.value)
    elif what in ("optimal_adversary_vi", "optimal_adversary_auto"):
        solver = "value_iteration" if what.endswith("vi") else "auto"
        out, runs, mem = timed(
            lambda: solve_optimal_adversary(samdp, policy, reward, solver=solver), repeats)
        rec.update(solver=solver, iterations=out.sweeps, full_backups=out.iterations,
                   value=out.value, iterations_kind=_adversary_iterations_kind(S, solver))
    elif what == "rso_step":
        t = time.perf_counter()
        model = LinearModel(samdp)
        rec["linear_model_build_seconds"] = time.perf_counter() - t
        rec["linear_model"] = "dense direct solves" if model.dense else "iterative"
        theta = torch.log(policy)
        phase_runs: list[dict[str, float]] = []

        def step():
            phase_runs.append({})
            return rso_step(samdp, model, theta, reward, phase_runs[-1])

        (adv, _), runs, mem = timed(step, repeats)
        best = min(range(len(runs)), key=lambda i: runs[i]["wall"])
        rec.update(iterations=adv.sweeps, full_backups=adv.iterations, value=adv.value,
                   iterations_kind=_adversary_iterations_kind(S, "auto") + " (adversary only)",
                   phase_seconds=phase_runs[best])
    else:
        raise ValueError(f"unknown measurement {what!r}")
    rec = _finish(rec, runs, mem)
    traffic = None
    if rec["iterations_kind"].startswith("Bellman") and what != "rso_step":
        traffic = compulsory_bytes(samdp, what, rec["iterations"], rec.get("full_backups"))
    if traffic is not None:
        rec["compulsory_bytes"] = traffic
        rec["bandwidth_gb_per_s"] = round(traffic / rec["seconds"] / 1e9, 3)
        if "triad_gb_per_s" in rec:
            rec["bandwidth_fraction"] = round(rec["bandwidth_gb_per_s"]
                                              / rec["triad_gb_per_s"], 3)
    if rec["iterations_kind"].startswith("Bellman"):
        rec["throughput_sajb_per_s"] = S * A * J * rec["iterations"] / rec["seconds"]
        rec["backups_per_s"] = rec["iterations"] / rec["seconds"]
    else:
        rec["throughput_sajb_per_s"] = None
    return rec


def _adversary_iterations_kind(S: int, solver: str) -> str:
    pi = solver == "policy_iteration" or (solver == "auto" and S <= POLICY_ITERATION_MAX_STATES)
    return "policy-iteration rounds" if pi else "Bellman backups"


def _finish(rec: dict, runs: list[dict[str, float]], mem: PeakRSS) -> dict:
    best = min(runs, key=lambda run: run["wall"])
    rec.update(seconds=best["wall"], cpu_seconds=best["cpu"],
               minor_page_faults=best["minor_faults"],
               all_seconds=[run["wall"] for run in runs],
               peak_rss_delta_mib=round(mem.delta_mib, 1),
               baseline_rss_mib=round(mem.baseline_kib / 1024, 1),
               peak_rss_mib=round(mem.peak_kib / 1024, 1), memory=mem.method)
    return rec


# ---------------------------------------------------------------------------- driver
def in_worker(n: int, what: str, repeats: int, threads: int) -> dict:
    """Run one measurement in a fresh Python process; return its JSON record."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", f"{n}:{what}",
           "--repeats", str(repeats), "--threads", str(threads)]
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=None, text=True, check=False)
    if proc.returncode != 0:
        return {"n": n, "states": n * n, "measurement": what,
                "error": f"worker exited with status {proc.returncode}"}
    return json.loads(proc.stdout)


def machine_info() -> dict:
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                if line.startswith("model name")), platform.processor())
    mem_kib = next(int(line.split()[1]) for line in open("/proc/meminfo")
                   if line.startswith("MemTotal"))
    return {"torch": torch.__version__, "python": platform.python_version(),
            "platform": platform.platform(), "cpu_model": cpu, "cpu_count": os.cpu_count(),
            "cpus_available": len(os.sched_getaffinity(0)),
            "torch_threads": torch.get_num_threads(),
            "torch_interop_threads": torch.get_num_interop_threads(),
            "memory_total_gib": round(mem_kib / 2**20, 1),
            "load_average_1_5_15min": [round(x, 2) for x in os.getloadavg()]}


def plan(sizes: list[int]) -> list[tuple[int, str]]:
    jobs = []
    for n in sizes:
        for what in MEASUREMENTS:
            if what == "optimal_adversary_auto" and n * n > POLICY_ITERATION_MAX_STATES:
                continue
            jobs.append((n, what))
    return jobs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="5,32,100,316,1000",
                    help="grid side lengths n (S = n^2), comma-separated")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed runs per measurement (best is reported)")
    ap.add_argument("--single-run-states", type=int, default=250_000,
                    help="grids with more states than this are timed once")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--out", help="also write the JSON to this file")
    ap.add_argument("--worker", help=argparse.SUPPRESS)  # internal: "n:measurement"
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    if args.worker:
        n, what = args.worker.split(":")
        print(json.dumps(run_measurement(int(n), what, args.repeats)))
        return 0

    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    machine = machine_info()  # the load average before the run
    start = time.perf_counter()
    results = []
    for n, what in plan(sizes):
        repeats = 1 if n * n > args.single_run_states else max(1, args.repeats)
        print(f"[tabular_scaling] {n}x{n} {what} (repeats={repeats}) ...", file=sys.stderr,
              flush=True)
        rec = in_worker(n, what, repeats, args.threads)
        results.append(rec)
        print(f"[tabular_scaling]   {rec.get('seconds', float('nan')):.4g} s, "
              f"peak +{rec.get('peak_rss_delta_mib', float('nan'))} MiB, "
              f"iterations {rec.get('iterations', '-')}  {rec.get('error', '')}",
              file=sys.stderr, flush=True)
    report = {
        "benchmark": "tabular_scaling",
        "grid": {**GRID, "sizes": sizes, "actions": 4, "outcomes_M": 4, "perturb_J": 5,
                 "policy": "softmax of N(0,1) logits, seed 1", "reward": "U[0,1), seed 1",
                 "adversary_for_policy_evaluation": "RandomAdversary (uniform over B(s))"},
        "library": {"POLICY_ITERATION_MAX_STATES": POLICY_ITERATION_MAX_STATES,
                    "LinearModel_DENSE_MAX_STATES": DENSE_MAX_STATES,
                    "FUSED_MIN_STATES": FUSED_MIN_STATES,
                    "NEURAL_SAMM_FUSED": os.environ.get("NEURAL_SAMM_FUSED", "auto"),
                    "tolerance": "library defaults (tol=1e-10)"},
        "machine": {**machine, "load_average_at_end": [round(x, 2) for x in os.getloadavg()]},
        "timing_method": "'seconds': time.perf_counter wall time, the best of "
                         "'all_seconds'; 'cpu_seconds' (time.process_time, user + system) "
                         "and 'minor_page_faults' (getrusage ru_minflt) of that same run. "
                         "One worker process per (size, measurement); import, grid build and "
                         "inputs excluded except in 'build'. Other processes on the machine "
                         "slow the wall time: compare cpu_seconds and the load averages.",
        "memory_method": MEMORY_METHOD,
        "throughput_definition": THROUGHPUT_DEFINITION,
        "traffic_definition": TRAFFIC_DEFINITION,
        "results": results,
        "total_seconds": round(time.perf_counter() - start, 1),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
