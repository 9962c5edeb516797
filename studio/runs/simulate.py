"""`studio simulate`: a simulated teacher trains the agent from pixels, headless, for N seeds.

Read straight down: the config (built from the flags by studio/commands/simulate.py) -> each seed's run
(``run_seed``: a ``studio.runtime.seed_run.SeedRun`` answered by a ``SimulatedTeacher``, in
``config.workers`` processes) beside the oracle's and a random policy's returns -> ``summarize``
(the curve pooled over seeds, ``studio.results.curves``) -> ``write_outputs``.

Outputs (``write_outputs``)::

    OUT/summary.json   aggregate curve and run figures (fields named in the README)
    OUT/curves.csv     one row per (seed, evaluation point): returns, and the world model's prediction quality
    OUT/curves.png     mean with a min-max band across seeds, oracle and random lines
    OUT/predictions.png  the first seed's world model at the end: real next frames above, its
                       predictions below, along an evaluation episode
    OUT/networks/seed-N.pt  each seed's network as its last evaluation used it (``studio.model.files.save_network``)
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import multiprocessing
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from studio.core.config import SimulateConfig
from studio.model.files import save_network
from studio.results.curves import CONTROL_HZ, QUALITY_FIELDS, curve_points, normalize, plot_curves, stage_summaries
from studio.runtime.evaluation import reference_returns
from studio.runtime.seed_run import SeedRun
from studio.runtime.world_model_io import WorldModelInit
from studio.teachers import SimulatedTeacher, load_oracle

PROGRESS_EVERY = 50

Progress = Callable[[int], None]


def run_seed(config: SimulateConfig, seed: int, progress: Progress | None = None, world_model_init: WorldModelInit | None = None) -> dict:
    """Train one seed with the simulated teacher; returns its evaluation curve and counters.
    ``world_model_init``: the world model it starts from (None: from nothing, as the paper)."""
    run = SeedRun(config, seed, world_model_init)
    teacher = SimulatedTeacher(
        oracle=load_oracle(config.oracle, config.env), config=config.teacher, rng=np.random.default_rng([seed, 3]), method=config.method
    )
    while not run.done:
        agent_action = run.begin_step()
        outcome = run.finish_step(teacher.correct(run.env, agent_action, run.step - 1, run.taught, run.stage_start))
        if outcome.episode_end is not None:
            teacher.reset()
        if progress is not None and run.step % PROGRESS_EVERY == 0:
            progress(PROGRESS_EVERY)
    if progress is not None and config.steps % PROGRESS_EVERY:
        progress(config.steps % PROGRESS_EVERY)
    return run.close()


# -- running many seeds ----------------------------------------------------------------------

_progress_queue = None


def _init_worker(queue) -> None:
    global _progress_queue
    _progress_queue = queue
    torch.set_num_threads(1)


def _run_seed_in_worker(config: SimulateConfig, seed: int, world_model_init: WorldModelInit | None) -> dict:
    return run_seed(config, seed, progress=_progress_queue.put, world_model_init=world_model_init)


def _references_in_worker(config: SimulateConfig) -> dict:
    torch.set_num_threads(1)
    return reference_returns(config)


def run(config: SimulateConfig, *, show_progress: bool = True, world_model_init: WorldModelInit | None = None) -> tuple[dict, list[dict]]:
    """Run every seed (in ``config.workers`` processes) and the reference policies; every seed's
    world model starts from ``world_model_init`` where one is given."""
    from tqdm import tqdm

    started = time.perf_counter()
    total = config.steps * len(config.seeds)
    bar = tqdm(
        total=total,
        unit="step",
        desc=f"simulate {config.env} {config.method}/{config.model.arch}",
        disable=not show_progress,
        file=sys.stderr,
        smoothing=0.05,
    )
    if config.workers == 1:
        references = reference_returns(config)
        results = [run_seed(config, seed, progress=bar.update, world_model_init=world_model_init) for seed in config.seeds]
    else:
        context = multiprocessing.get_context("spawn")
        queue = context.Manager().Queue()
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=config.workers, mp_context=context, initializer=_init_worker, initargs=(queue,)
        ) as pool:
            ref_future = pool.submit(_references_in_worker, config)
            futures = [pool.submit(_run_seed_in_worker, config, seed, world_model_init) for seed in config.seeds]
            pending = set(futures) | {ref_future}
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=0.2)
                while not queue.empty():
                    bar.update(queue.get())
                for future in done:
                    future.result()  # raise a worker's error here, not later
            while not queue.empty():
                bar.update(queue.get())
            references = ref_future.result()
            results = [f.result() for f in futures]
    bar.close()
    summary = summarize(
        config,
        references,
        results,
        time.perf_counter() - started,
        world_model_init=world_model_init.record() if world_model_init is not None else None,
    )
    return summary, results


def summarize(
    config: SimulateConfig, references: dict, results: list[dict], wall_seconds: float, world_model_init: dict | None = None
) -> dict:
    """summary.json's fields. ``world_model_init``: the record (``WorldModelInit.record``) of the world
    model the seeds started from, None for a cold start."""
    rate_names = list(results[0]["curve"][0].get("success_rates", {}))  # the env's, in its order
    curve = curve_points(references, results)
    total_steps = config.steps * len(results)
    seed_seconds = sum(r["wall_seconds"] for r in results)
    return {
        "env": config.env,
        "method": config.method,
        "arch": config.model.arch,
        "seeds": list(config.seeds),
        "steps": config.steps,
        "oracle_return": references["oracle_return"],
        "random_return": references["random_return"],
        "curve": curve,
        "final_normalized_mean": curve[-1]["normalized_mean"],
        "final_return_mean": curve[-1]["return_mean"],
        "feedback_steps_mean": float(np.mean([r["feedback_steps"] for r in results])),
        "mistakes_mean": float(np.mean([r.get("mistakes", 0) for r in results])),
        **{name: curve[-1][name] for name in QUALITY_FIELDS},
        "success_rates": rate_names,  # each a field here (the last evaluation's) and in every curve point
        **{name: curve[-1][name] for name in rate_names},
        "wm_updates_per_step": float(sum(r["wm_updates"] for r in results) / total_steps),
        "rested_share": float(sum(r.get("rested_steps", 0) for r in results) / total_steps),  # of the steps, learning rested
        "wall_seconds": wall_seconds,
        "steps_per_second": float(total_steps / seed_seconds),
        "eval_episodes": config.eval_episodes,
        "eval_every": config.eval_every,
        "workers": config.workers,
        "config": config.to_dict(),
        "world_model_init": world_model_init,
        **({"stages": stage_summaries(config.curriculum, curve, rate_names)} if config.curriculum is not None else {}),
        "torch": torch.__version__,
    }


def write_outputs(out: Path, summary: dict, results: list[dict]) -> None:
    """summary.json, curves.csv (one row per seed and evaluation point) and curves.png."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out / "curves.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "step", "minutes_at_20hz", "return", "normalized", "eval_returns", *QUALITY_FIELDS])
        for r in results:
            for point in r["curve"]:
                value = float(np.mean(point["returns"]))
                quality = ["" if point.get(name) is None else f"{point[name]:.4e}" for name in QUALITY_FIELDS]
                writer.writerow(
                    [
                        r["seed"],
                        point["step"],
                        round(point["step"] / CONTROL_HZ / 60, 4),
                        round(value, 4),
                        round(normalize(value, summary), 4),
                        " ".join(f"{x:.3f}" for x in point["returns"]),
                        *quality,
                    ]
                )
    plot_curves(out / "curves.png", [summary])
    write_preview(out / "predictions.png", results[0]["preview"])
    for r in results:
        if r.get("network") is not None:
            save_network(
                out / "networks" / f"seed-{r['seed']}.pt",
                r["network"],
                summary["config"],
                seed=r["seed"],
                last_returns=r["curve"][-1]["returns"],
            )


def write_preview(path: Path, preview: np.ndarray, scale: int = 3) -> None:
    """Two rows of frames (real, predicted), upscaled, with a gap between them."""
    import cv2

    rows, count, size = preview.shape[:3]
    canvas = np.full((rows * (size + 4), count * (size + 4)), 255, dtype=np.uint8)
    for r in range(rows):
        for c in range(count):
            canvas[r * (size + 4) : r * (size + 4) + size, c * (size + 4) : c * (size + 4) + size] = preview[r, c]
    cv2.imwrite(str(path), cv2.resize(canvas, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST))
