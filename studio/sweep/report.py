"""`studio report SWEEP_DIR`: every configuration of a `studio sweep`, its seeds pooled.

Reads only OUT/sweep.json and each finished run's summary.json (json, numpy, matplotlib: no
torch, so a report is quick and runs where torch is not installed). A sweep still running, or
stopped, is reported as far as it got: each row says how many of its seeds have finished.
Outputs, in ``OUT/report`` unless told otherwise::

    curves_<env>.png   one plot per env: per configuration the normalised mean return across seeds,
                       its 95 % bootstrap interval (dark band) and its min-max (light band)
    table.md           per env one table, a row per configuration, the paper's numbers beside ours
    table.csv          the same rows, one column per figure
    report.json        the same rows and the formulas

Figures, per configuration (R: a seed's mean evaluation return; 0 = the uniform-random policy):

    normalised          (R - R_random) / (R_oracle - R_random), 1 = the oracle teacher
    95 % interval       percentile bootstrap of the mean over seeds (10 000 resamples, fixed rng)
    vs DAgger-Full      (R - R_random) / (R_ref - R_random), R_ref the mean final return of the
                        dagger/full configuration with the same other settings (the paper's Table I)
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studio.core.errors import StudioError
from studio.results import paper
from studio.results.curves import REACHED, normalize
from studio.sweep import RUN_FILE, RUNS, SWEEP_FILE

RESAMPLES = 10_000
LEVEL = 0.95
COLUMNS = (
    "configuration",
    "label",
    "env",
    "method",
    "arch",
    "point",
    "seeds",
    "seeds_planned",
    "steps",
    "final_normalized_mean",
    "final_normalized_ci_low",
    "final_normalized_ci_high",
    "final_normalized_min",
    "final_normalized_max",
    "curve_normalized_mean",
    "final_return_mean",
    "feedback_steps_mean",
    "steps_to_reach",
    "run_minutes",
    "oracle_return",
    "random_return",
    "vs_reference",
    "paper_table_i",
    "paper_finding",
)


@dataclass(frozen=True)
class Configuration:
    """One configuration of the sweep and the summaries of its finished runs.

    Args:
        key: the hash of its config without the seed (``PlannedRun.configuration``).
        env, method, arch: its task, learning rule and network.
        point: its grid values (config field path -> value).
        label: how plots and tables name it (method / arch, then the grid keys that vary).
        summaries: summary.json of each finished seed, in seed order.
        planned: how many seeds the sweep has for it.
    """

    key: str
    env: str
    method: str
    arch: str
    point: dict
    label: str
    summaries: tuple[dict, ...]
    planned: int

    def per_seed(self, field: str) -> np.ndarray:
        """(seeds, evaluation points) of one curve field (``normalized_mean``, ``return_mean``)."""
        return np.array([[p[field] for p in s["curve"]] for s in self.summaries], dtype=float)

    @property
    def steps(self) -> list[int]:
        return [p["step"] for p in self.summaries[0]["curve"]]


def _label(entry: dict, varying: list[str]) -> str:
    extra = [f"{field.split('.')[-1]}={entry['point'][field]}" for field in varying if field not in ("env", "method", "model.arch")]
    return f"{entry['method']} / {entry['arch']}" + (f", {', '.join(extra)}" if extra else "")


def load_sweep(folder: Path) -> list[Configuration]:
    """The sweep's configurations (in sweep.json's order) with their finished runs."""
    sweep_path = folder / SWEEP_FILE
    try:
        sweep = json.loads(sweep_path.read_text())
        entries, grid = sweep["configurations"], sweep["grid"]
    except FileNotFoundError:
        raise StudioError(f"{folder} has no {SWEEP_FILE}: give a folder written by `studio sweep --out`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise StudioError(f"{sweep_path} is corrupt ({exc!r}); run the `studio sweep` command again to rewrite it") from None
    varying = [field for field, values in grid.items() if len(values) > 1]
    configurations = []
    for entry in entries:
        summaries = []
        for run in entry["runs"]:
            run_folder = folder / RUNS / run["name"]
            if not (run_folder / RUN_FILE).is_file():
                continue  # not finished (yet)
            try:
                summaries.append(json.loads((run_folder / "summary.json").read_text()))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise StudioError(
                    f"{run_folder / 'summary.json'} is corrupt ({exc}); delete {run_folder} and run the sweep again to redo it"
                ) from None
        configurations.append(
            Configuration(
                key=entry["configuration"],
                env=entry["env"],
                method=entry["method"],
                arch=entry["arch"],
                point=entry["point"],
                label=_label(entry, varying),
                summaries=tuple(summaries),
                planned=len(entry["runs"]),
            )
        )
    if not any(c.summaries for c in configurations):
        raise StudioError(f"{folder}: no run of the sweep has finished yet: nothing to report")
    return configurations


def bootstrap_interval(values: np.ndarray, *, resamples: int = RESAMPLES, level: float = LEVEL, seed: int = 0) -> np.ndarray:
    """Percentile bootstrap interval of the mean over axis 0 (the seeds), for every column.

    Returns:
        (2, ...) the interval's low and high ends; both the value itself for one seed.
    """
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n == 1:
        return np.stack([values[0], values[0]])
    picks = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    means = values[picks].mean(axis=1)
    tail = (1 - level) / 2 * 100
    return np.percentile(means, [tail, 100 - tail], axis=0)


def _others(c: Configuration) -> tuple:
    """What identifies a configuration apart from its method and arch (to find its DAgger-Full)."""
    return (c.env, tuple(sorted((k, json.dumps(v)) for k, v in c.point.items() if k not in ("method", "model.arch"))))


def reference_of(c: Configuration, configurations: list[Configuration]) -> Configuration | None:
    """The finished dagger/full configuration with the same env and other settings, if any."""
    method, arch = paper.TABLE_I_REFERENCE
    return next((o for o in configurations if o.summaries and o.method == method and o.arch == arch and _others(o) == _others(c)), None)


def configuration_row(c: Configuration, configurations: list[Configuration]) -> dict:
    """The table's figures for one configuration with finished runs (numbers; None where none)."""
    normalized = c.per_seed("normalized_mean")
    final = normalized[:, -1]
    low, high = bootstrap_interval(final)
    mean_curve = normalized.mean(axis=0)
    later = [i for i, step in enumerate(c.steps) if step > 0] or [len(c.steps) - 1]
    first = c.summaries[0]
    final_return = float(np.mean([s["final_return_mean"] for s in c.summaries]))
    reference, vs_reference = reference_of(c, configurations), None
    if reference is not None:
        ref_return = float(np.mean([s["final_return_mean"] for s in reference.summaries]))
        ref_random = reference.summaries[0]["random_return"]
        if abs(ref_return - ref_random) > 1e-9:
            vs_reference = normalize(final_return, {"oracle_return": ref_return, "random_return": ref_random})
    reached = next((step for step, value in zip(c.steps, mean_curve) if value >= REACHED), None)
    return {
        "configuration": c.key,
        "label": c.label,
        "env": c.env,
        "method": c.method,
        "arch": c.arch,
        "point": c.point,
        "seeds": len(c.summaries),
        "seeds_planned": c.planned,
        "steps": first["steps"],
        "final_normalized_mean": float(final.mean()),
        "final_normalized_ci_low": float(low),
        "final_normalized_ci_high": float(high),
        "final_normalized_min": float(final.min()),
        "final_normalized_max": float(final.max()),
        "curve_normalized_mean": float(mean_curve[later].mean()),
        "final_return_mean": final_return,
        "feedback_steps_mean": float(np.mean([s["feedback_steps_mean"] for s in c.summaries])),
        "steps_to_reach": reached,
        "run_minutes": float(sum(s["wall_seconds"] for s in c.summaries) / 60),
        "oracle_return": first["oracle_return"],
        "random_return": first["random_return"],
        "vs_reference": vs_reference,
        "paper_table_i": paper.table_i(c.env, c.method, c.arch),
        "paper_finding": paper.finding(c.env, c.method, c.arch),
    }


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "env"


def plot_env(path: Path, env: str, configurations: list[Configuration]) -> None:
    """The normalised learning curves of one env's configurations: mean, 95 % interval, min-max."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    colors = plt.get_cmap("tab10" if len(configurations) <= 10 else "tab20").colors
    for k, c in enumerate(configurations):
        normalized, color = c.per_seed("normalized_mean"), colors[k % len(colors)]
        low, high = bootstrap_interval(normalized)
        ax.plot(c.steps, normalized.mean(axis=0), lw=2, color=color, label=f"{c.label} ({len(c.summaries)} seeds)")
        ax.fill_between(c.steps, low, high, color=color, alpha=0.3, lw=0)
        ax.fill_between(c.steps, normalized.min(axis=0), normalized.max(axis=0), color=color, alpha=0.1, lw=0)
    ax.axhline(1.0, color="tab:green", ls="--", lw=1.2, label="oracle teacher")
    ax.axhline(0.0, color="tab:gray", ls=":", lw=1.2, label="random policy")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("normalised evaluation return")
    ax.set_title(f"{env}: mean over seeds, 95 % bootstrap interval (dark), min-max (light)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _number(value: float | None, digits: int = 3) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def markdown(folder: Path, rows: list[dict], missing: list[Configuration]) -> str:
    """table.md: the formulas, then one table per env with the paper's numbers beside ours."""
    lines = [
        f"# Sweep {folder.resolve().name}",
        "",
        "normalised = (R - R_random) / (R_oracle - R_random) at the last evaluation, R a seed's mean evaluation "
        "return; mean over seeds, its 95 % percentile-bootstrap interval (10 000 resamples) and [min, max]; "
        "0 = uniform-random policy, 1 = the oracle teacher.",
        "mean after step 0: the normalised mean averaged over every evaluation after step 0.",
        f"steps to {REACHED}: the first evaluation step whose normalised mean is >= {REACHED}.",
        "vs DAgger-Full = (R - R_random) / (R_ref - R_random), R_ref the mean final return of the dagger / full "
        "configuration with the same other settings (the paper's Table I normalises so); paper: Table I's number "
        "(occluded car racing only; the pendulum and mountain car figures are curves, their findings are below).",
    ]
    header = [
        "configuration",
        "seeds",
        "final normalised",
        "95 % interval",
        "[min, max]",
        "mean after step 0",
        "final return",
        "feedback steps",
        f"steps to {REACHED}",
        "vs DAgger-Full",
        "paper (Table I)",
    ]
    for env in dict.fromkeys(row["env"] for row in rows):
        lines += ["", f"## {env}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        findings = []
        for row in (r for r in rows if r["env"] == env):
            seeds = str(row["seeds"]) if row["seeds"] == row["seeds_planned"] else f"{row['seeds']} of {row['seeds_planned']}"
            lines.append(
                "| "
                + " | ".join(
                    [
                        row["label"],
                        seeds,
                        f"**{row['final_normalized_mean']:.3f}**",
                        f"[{row['final_normalized_ci_low']:.3f}, {row['final_normalized_ci_high']:.3f}]",
                        f"[{row['final_normalized_min']:.3f}, {row['final_normalized_max']:.3f}]",
                        f"{row['curve_normalized_mean']:.3f}",
                        f"{row['final_return_mean']:.1f}",
                        f"{row['feedback_steps_mean']:.0f}",
                        "never" if row["steps_to_reach"] is None else str(row["steps_to_reach"]),
                        _number(row["vs_reference"], 2),
                        _number(row["paper_table_i"], 2),
                    ]
                )
                + " |"
            )
            finding = f"{row['method']}: {row['paper_finding']}" if row["paper_finding"] else None
            if finding and finding not in findings:
                findings.append(finding)
        if findings:
            lines += ["", "The paper's findings (Full):", ""] + [f"- {text}" for text in findings]
    if missing:
        lines += ["", "No run finished yet: " + ", ".join(f"{c.env} {c.label}" for c in missing) + "."]
    return "\n".join(lines) + "\n"


def write_sweep_report(folder: Path, out: Path | None = None) -> tuple[Path, list[dict]]:
    """Plots, table.md, table.csv and report.json for the sweep in ``folder``; returns (out, rows)."""
    configurations = load_sweep(folder)
    out = out or folder / "report"
    out.mkdir(parents=True, exist_ok=True)
    finished = [c for c in configurations if c.summaries]
    rows = [configuration_row(c, configurations) for c in finished]
    plots = {}
    for env in dict.fromkeys(c.env for c in finished):
        plots[env] = out / f"curves_{_slug(env)}.png"
        plot_env(plots[env], env, [c for c in finished if c.env == env])
    missing = [c for c in configurations if not c.summaries]
    (out / "table.md").write_text(markdown(folder, rows, missing))
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in rows:
            writer.writerow(
                [json.dumps(row[k]) if k == "point" else ("never" if k == "steps_to_reach" and row[k] is None else row[k]) for k in COLUMNS]
            )
    (out / "report.json").write_text(
        json.dumps(
            {
                "sweep": str(folder),
                "plots": {env: path.name for env, path in plots.items()},
                "formulas": {
                    "normalized": "(R - R_random) / (R_oracle - R_random)",
                    "interval": f"percentile bootstrap of the mean over seeds, {RESAMPLES} resamples, level {LEVEL}",
                    "vs_reference": "(R - R_random) / (R_ref - R_random), R_ref the dagger/full configuration's mean final return",
                    "curve_normalized_mean": "mean of the normalised mean over the evaluations after step 0",
                    "steps_to_reach": f"first evaluation step with normalised mean >= {REACHED}; null: never",
                },
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    return out, rows
