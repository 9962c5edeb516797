"""Learning curves without torch: the normalisation, a summary's curve points and the plot.

`studio simulate` computes its summary with these; `studio report` and the sweep report read
summary.json files and draw them with the same code, so that drawing a plot never loads torch or
the learners (tests/test_report.py checks that importing ``studio.results.report`` leaves torch out).

A curve point (summary.json's ``curve``, one per evaluation step)::

    step, return_mean/min/max          the seeds' mean evaluation returns (min and max over seeds)
    normalized_mean/min/max            the same, normalised: (R - R_random) / (R_oracle - R_random)
    mistakes_mean, feedback_steps_mean the teacher's figures, mean over seeds
    wm_eval_loss, copy_eval_loss, mean_eval_loss   the world model's prediction quality (QUALITY_FIELDS)
    <rate>                             each success rate the env declares, mean over seeds
    stage                              with stages: the stage evaluated
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CONTROL_HZ = 20.0  # the paper's 0.05 s steps: a curve's steps as minutes of teaching
QUALITY_FIELDS = ("wm_eval_loss", "copy_eval_loss", "mean_eval_loss")
REACHED = 0.9  # the normalised mean that counts as "reached the oracle" in steps_to_reach


def normalize(value: float, references: dict) -> float:
    """(R - R_random) / (R_oracle - R_random): 0 is the random policy, 1 the teacher."""
    oracle, random = references["oracle_return"], references["random_return"]
    return (value - random) / (oracle - random if abs(oracle - random) > 1e-9 else 1.0)


def mean_of(values) -> float | None:
    """The mean of the values that are not None; None if none is."""
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def curve_points(references: dict, results: list[dict]) -> list[dict]:
    """summary.json's ``curve``: the seeds' evaluations (each result's ``curve``) pooled per step."""
    rate_names = list(results[0]["curve"][0].get("success_rates", {}))  # the env's, in its order
    curve = []
    for i, point in enumerate(results[0]["curve"]):
        per_seed = np.array([float(np.mean(r["curve"][i]["returns"])) for r in results])
        curve.append(
            {
                "step": point["step"],
                "return_mean": float(per_seed.mean()),
                "return_min": float(per_seed.min()),
                "return_max": float(per_seed.max()),
                "normalized_mean": float(normalize(per_seed.mean(), references)),
                "normalized_min": float(normalize(per_seed.min(), references)),
                "normalized_max": float(normalize(per_seed.max(), references)),
                "mistakes_mean": float(np.mean([r["curve"][i].get("mistakes", 0) for r in results])),
                "feedback_steps_mean": mean_of(r["curve"][i].get("feedback_steps") for r in results),
                **{name: mean_of(r["curve"][i].get(name) for r in results) for name in QUALITY_FIELDS},
                **{name: mean_of(r["curve"][i]["success_rates"][name] for r in results) for name in rate_names},
                **({"stage": point["stage"]} if "stage" in point else {}),
            }
        )
    return curve


def stage_summaries(curriculum, curve: list[dict], rate_names: list[str]) -> list[dict]:
    """summary.json's ``stages``: each stage's name, steps, the step it starts after, and its end
    figures (the seeds' mean return, normalised return and success rates at its last step,
    evaluated with its own settings). ``curriculum``: the run's ``CurriculumConfig``."""
    by_step = {point["step"]: point for point in curve}
    keep = ("step", "return_mean", "return_min", "return_max", "normalized_mean", *rate_names)
    stages = []
    for start, (name, steps) in zip(curriculum.start_steps(), curriculum.stages):
        end = by_step.get(start + steps)
        stages.append({"name": name, "steps": steps, "start_step": start, "end": None if end is None else {k: end.get(k) for k in keep}})
    return stages


def steps_to_reach(summary: dict, threshold: float = REACHED) -> int | None:
    """The first evaluation step whose normalised mean is >= threshold; None if none is."""
    return next((p["step"] for p in summary["curve"] if p["normalized_mean"] >= threshold), None)


def curve_mean(summary: dict) -> float:
    """The normalised mean averaged over every evaluation after step 0: the area under the learning
    curve, steadier than the last point when single evaluations swing (car racing's do)."""
    later = [p["normalized_mean"] for p in summary["curve"] if p["step"] > 0]
    return float(sum(later) / len(later)) if later else float(summary["curve"][-1]["normalized_mean"])


def plot_curves(path: Path, summaries: list[dict], title: str | None = None, names: list[str] | None = None) -> None:
    """Mean return with a min-max band across seeds, per run; oracle and random as lines. Where the
    first run's env has success rates (``success_rates``), a second panel shows their means.

    ``names``: a legend name per run (default: method / arch), for runs that share both.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rate_names = summaries[0].get("success_rates") or []
    if rate_names:
        fig, (ax, rates_ax) = plt.subplots(2, 1, figsize=(7, 6.6), dpi=120, sharex=True, height_ratios=(3, 2))
        _plot_rates(rates_ax, summaries, rate_names, names)
    else:
        fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for k, summary in enumerate(summaries):
        steps = [p["step"] for p in summary["curve"]]
        name = names[k] if names else f"{summary['method']} / {summary['arch']}"
        label = f"{name} ({len(summary['seeds'])} seeds)"
        ax.plot(steps, [p["return_mean"] for p in summary["curve"]], lw=2, label=label)
        ax.fill_between(steps, [p["return_min"] for p in summary["curve"]], [p["return_max"] for p in summary["curve"]], alpha=0.25)
    first = summaries[0]
    ax.axhline(first["oracle_return"], color="tab:green", ls="--", lw=1.2, label="oracle teacher")
    ax.axhline(first["random_return"], color="tab:gray", ls=":", lw=1.2, label="random policy")
    if not rate_names:
        ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title or f"{first['env']}: learning from pixels with a simulated teacher")
    minutes = ax.secondary_xaxis("top", functions=(lambda s: s / CONTROL_HZ / 60, lambda m: m * CONTROL_HZ * 60))
    minutes.set_xlabel("minutes of teaching at 20 Hz")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_rates(ax, summaries: list[dict], rate_names: list[str], names: list[str] | None) -> None:
    """Each run's mean success rates against steps, one line style per rate."""
    styles = ("-", "--", ":", "-.")
    for k, summary in enumerate(summaries):
        name = names[k] if names else f"{summary['method']} / {summary['arch']}"
        steps = [p["step"] for p in summary["curve"]]
        for rate, style in zip(rate_names, styles * len(rate_names)):
            values = [np.nan if p.get(rate) is None else p[rate] for p in summary["curve"]]
            ax.plot(steps, values, ls=style, lw=1.6, color=f"C{k}", label=f"{name}: {rate.replace('_', ' ')}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation rate")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
