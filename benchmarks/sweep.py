"""Sweep backends: one small sweep on the local pool at 1 and 2 workers and on a local 2-CPU Ray.

    python benchmarks/sweep.py [--steps 200] [--seeds 4] [--skip-ray] [--record]

The sweep is 2 methods (dcoach, hg_dagger) x --seeds seeds of pendulum/full, --steps steps each
(8 short runs by default), every mode into a fresh temporary folder so nothing is reused. Each
mode is the `studio sweep` command printed, timed from start to exit (imports, the pool's or
Ray's start-up and the driver's writing included: what a user waits for). Reported:

    speedup         wall(local, 1 worker) / wall(mode)
    run seconds     the runs' own time (the sum of their summary.json wall_seconds), the work
    Ray overhead    per task: (wall(ray, 2 CPUs) - wall(local, 2 workers)) / runs, seconds of wall;
                    and, measured apart on a warm local Ray, ray.init's seconds and the round trip
                    of a no-op num_cpus=1 task (100 of them, 2 at a time)

It also checks that the three modes' curves are identical. Prints the figures; --record also
appends a row to benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from learning import studio_command  # noqa: E402
from record import append_row, machine  # noqa: E402

SECTION = "Sweep backends (`benchmarks/sweep.py`)"
HEADER = [
    "date",
    "command",
    "machine",
    "runs",
    "wall local 1 / local 2 / ray 2 (s)",
    "speedup local 2 / ray 2",
    "Ray overhead",
    "identical curves",
]
MODES = {
    "local-1": ["--backend", "local", "--workers", "1"],
    "local-2": ["--backend", "local", "--workers", "2"],
    "ray-2": ["--backend", "ray", "--workers", "2"],
}


def spec_text(steps: int, seeds: int) -> str:
    return (
        f'[base]\nenv = "pendulum"\nsteps = {steps}\neval_every = {max(1, steps // 2)}\neval_episodes = 1\n'
        f'episode_steps = 50\n\n[grid]\nmethod = ["dcoach", "hg_dagger"]\nseeds = {seeds}\n'
    )


def run_mode(spec: Path, out: Path, flags: list[str]) -> dict:
    args = ["sweep", str(spec), "--out", str(out), "--quiet", *flags]
    print("studio " + shlex.join(args), flush=True)
    started = time.perf_counter()
    subprocess.run([*studio_command(), *args], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    summaries = {p.parent.name: json.loads(p.read_text()) for p in sorted((out / "runs").glob("*/summary.json"))}
    return {
        "wall": wall,
        "run_seconds": sum(s["wall_seconds"] for s in summaries.values()),
        "curves": {name: s["curve"] for name, s in summaries.items()},
    }


def ray_costs(tasks: int = 100) -> dict:
    """ray.init's seconds on this machine and a no-op task's round trip on the warm local Ray."""
    import ray

    started = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    init = time.perf_counter() - started

    @ray.remote(num_cpus=1)
    def noop(x):
        return x

    ray.get([noop.remote(i) for i in range(4)])  # start the workers
    started = time.perf_counter()
    ray.get([noop.remote(i) for i in range(tasks)])
    per_task = (time.perf_counter() - started) / tasks
    ray.shutdown()
    return {"init_seconds": init, "noop_task_ms": per_task * 1000}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="steps per run")
    parser.add_argument("--seeds", type=int, default=4, help="seeds per method (2 methods)")
    parser.add_argument("--skip-ray", action="store_true", help="only the local backend")
    parser.add_argument("--record", action="store_true", help="append a row to benchmarks/results/records.md")
    args = parser.parse_args()
    modes = {k: v for k, v in MODES.items() if not (args.skip_ray and k.startswith("ray"))}
    results = {}
    with tempfile.TemporaryDirectory(prefix="studio-sweep-bench-") as tmp:
        spec = Path(tmp) / "spec.toml"
        spec.write_text(spec_text(args.steps, args.seeds))
        for mode, flags in modes.items():
            results[mode] = run_mode(spec, Path(tmp) / mode, flags)
    runs = 2 * args.seeds
    base = results["local-1"]["wall"]
    same = {mode: r["curves"] == results["local-1"]["curves"] for mode, r in results.items() if mode != "local-1"}
    identical = all(same.values())
    figures = {
        mode: {"wall_seconds": round(r["wall"], 1), "run_seconds": round(r["run_seconds"], 1), "speedup": round(base / r["wall"], 2)}
        for mode, r in results.items()
    }
    overhead = None
    if "ray-2" in results:
        overhead = {
            "extra_wall_per_run_seconds": round((results["ray-2"]["wall"] - results["local-2"]["wall"]) / runs, 2),
            **{k: round(v, 2) for k, v in ray_costs().items()},
        }
    print(
        json.dumps(
            {
                "runs": runs,
                "steps": args.steps,
                "modes": figures,
                "ray_overhead": overhead,
                "identical_curves": identical,
                "identical_to_local_1": same,
            },
            indent=2,
        )
    )
    if args.record:
        walls = " / ".join(f"{figures[m]['wall_seconds']:.1f}" if m in figures else "—" for m in MODES)
        speedups = " / ".join(f"{figures[m]['speedup']:.2f}x" if m in figures else "—" for m in ("local-2", "ray-2"))
        ray_text = (
            "—"
            if overhead is None
            else f"{overhead['extra_wall_per_run_seconds']:.2f} s of wall per run over local 2; "
            f"ray.init {overhead['init_seconds']:.1f} s; no-op task {overhead['noop_task_ms']:.1f} ms"
        )
        append_row(
            SECTION,
            HEADER,
            [
                f"{datetime.now(UTC):%Y-%m-%d}",
                "`python benchmarks/sweep.py " + shlex.join(sys.argv[1:]) + "`",
                machine(),
                f"{runs} x {args.steps} steps",
                walls,
                speedups,
                ray_text,
                str(identical),
            ],
        )


if __name__ == "__main__":
    main()
