"""The README's Python tour at one torch thread and at torch's default, on a quiet machine
and beside competing processes (issue 15, item 3; prints JSON).

What it runs: the first ```python block of README.md (paper grid: uniform adversary, best
response, RSO, optimal adversary, feature expectations, SAMM-IRL, Max-Margin IRL), each time
in a fresh ``python -c`` process that times the block itself (imports excluded; one untimed
warm-up pass of the block first), under ``torch.set_num_threads(T)`` for T = 1 and T = torch's
default (the core count unless ``OMP_NUM_THREADS`` says otherwise), in two conditions:

- ``quiet``: nothing else started by this benchmark (the JSON records the load average, since
  other work on the machine is not under its control);
- ``busy``: ``--competitors`` processes (default: one per core) each spinning a pure-Python
  loop, started before and stopped after the condition's runs: a sweep or a second run.

Each (condition, threads) cell runs ``--repeats`` times, interleaved with the other thread
setting so that a burst of load hits both; the JSON gives every wall and CPU time, the
median, and ``default_over_one`` = median(default) / median(1) per condition (issue 15's
target: within 1.3x).

Run from the repository root::

    .venv/bin/python benchmarks/threads.py                 # about 1-2 min on 2 cores
    .venv/bin/python benchmarks/threads.py --repeats 5 --out threads.json
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _report import add_out, emit

ROOT = Path(__file__).resolve().parent.parent

#: the child: set the threads, run the tour once untimed, then timed; print wall and CPU
CHILD = """
import sys, time, torch
torch.set_num_threads({threads})
code = compile(open({path!r}).read(), "README tour", "exec")
exec(code, {{}})
wall, cpu = time.perf_counter(), time.process_time()
exec(code, {{}})
print(time.perf_counter() - wall, time.process_time() - cpu, torch.get_num_threads())
"""

#: a competitor: a pure-Python busy loop (no torch: its own threads would not matter)
SPIN = "import time\nend = time.time() + {seconds}\nwhile time.time() < end: pass\n"


def readme_tour() -> str:
    """The first ```python block of README.md, its print silenced."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(r"```python\n(.*?)```", text, re.S)
    if match is None:
        raise SystemExit("benchmarks/threads.py: README.md has no ```python block")
    return match.group(1).replace("print(", "(lambda *a, **k: None)(")


def run_once(path: Path, threads: int) -> dict:
    """One fresh process: the tour's wall and CPU seconds at ``threads`` torch threads."""
    out = subprocess.run([sys.executable, "-c", CHILD.format(threads=threads, path=str(path))],
                         capture_output=True, text=True, cwd=ROOT, check=False)
    if out.returncode:
        raise SystemExit(f"benchmarks/threads.py: the tour failed: {out.stderr.strip()[-500:]}")
    wall, cpu, used = out.stdout.split()
    return {"wall_s": round(float(wall), 4), "cpu_s": round(float(cpu), 4),
            "threads": int(used)}


def cell_summary(runs: list[dict]) -> dict:
    walls = [r["wall_s"] for r in runs]
    return {"median_wall_s": round(statistics.median(walls), 4), "min_wall_s": min(walls),
            "median_cpu_s": round(statistics.median(r["cpu_s"] for r in runs), 4),
            "runs": runs}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--competitors", type=int, default=os.cpu_count() or 2,
                   help="busy processes of the busy condition (default: one per core)")
    p.add_argument("--conditions", default="quiet,busy")
    add_out(p)
    args = p.parse_args()
    import torch

    default = torch.get_num_threads()
    settings = sorted({1, default})
    tour = Path(os.environ.get("TMPDIR", "/tmp")) / f"neural_samm_tour_{os.getpid()}.py"
    tour.write_text(readme_tour(), encoding="utf-8")
    result: dict = {"benchmark": "threads", "cores": os.cpu_count(),
                    "default_threads": default, "repeats": args.repeats,
                    "competitors": args.competitors, "conditions": {}}
    try:
        for condition in args.conditions.split(","):
            spinners = []
            if condition == "busy":
                spinners = [subprocess.Popen([sys.executable, "-c", SPIN.format(seconds=3600)])
                            for _ in range(args.competitors)]
                time.sleep(0.5)
            elif condition != "quiet":
                raise SystemExit(f"--conditions: {condition!r} is not quiet or busy")
            load = os.getloadavg()[0]
            runs: dict[int, list[dict]] = {t: [] for t in settings}
            try:
                for i in range(args.repeats):
                    for t in settings:
                        runs[t].append(run_once(tour, t))
                        print(f"{condition} threads={t} run {i}: {runs[t][-1]}",
                              file=sys.stderr, flush=True)
            finally:
                for s in spinners:
                    s.kill()
                    s.wait()
            cells = {str(t): cell_summary(r) for t, r in runs.items()}
            entry = {"load_average_1min_at_start": round(load, 2), "threads": cells}
            entry["default_over_one"] = round(cells[str(default)]["median_wall_s"]
                                              / cells["1"]["median_wall_s"], 3)
            result["conditions"][condition] = entry
    finally:
        tour.unlink(missing_ok=True)
    emit(result, args.out, indent=1)


if __name__ == "__main__":
    main()
