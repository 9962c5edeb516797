"""`studio report`: several `studio simulate` runs side by side, one plot and one table.

Each RUN_DIR is a folder written by ``studio simulate --out``; its summary.json gives the curve
and the run figures, its curves.csv the per-seed returns at the last evaluation. Outputs::

    FOLDER/curves.png   every run's mean return with its min-max band across seeds (plot_curves)
    FOLDER/table.md     one row per run, the formulas above the table
    FOLDER/table.csv    the same rows, one column per figure
    FOLDER/report.json  the same rows, the reference run and the formulas

Two normalisations (both 0 = the uniform-random policy on the evaluation seeds):

    normalized     (R - R_random) / (R_oracle - R_random)   1 = the oracle teacher
    vs_reference   (R - R_random) / (R_ref - R_random)      1 = the --normalize-to run's final
                                                            return (the paper's Table I: DAgger-Full)
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

from studio.core.errors import StudioError
from studio.results.curves import REACHED, curve_mean, normalize, plot_curves, steps_to_reach

SUMMARY = "summary.json"
CURVES = "curves.csv"

COLUMNS = (
    "run",
    "env",
    "method",
    "arch",
    "seeds",
    "steps",
    "final_normalized_mean",
    "final_normalized_min",
    "final_normalized_max",
    "curve_normalized_mean",
    "final_return_mean",
    "feedback_steps_mean",
    "steps_to_reach",
    "wall_minutes",
    "oracle_return",
    "random_return",
    "vs_reference",
)
_REQUIRED = (
    "env",
    "method",
    "arch",
    "seeds",
    "steps",
    "oracle_return",
    "random_return",
    "curve",
    "final_normalized_mean",
    "final_return_mean",
    "feedback_steps_mean",
    "wall_seconds",
)


@dataclass(frozen=True)
class Run:
    """One `studio simulate` output folder, read and checked.

    Args:
        path: the folder.
        summary: its summary.json.
        final_normalized: per seed, the normalised return at the last evaluation (from curves.csv).
    """

    path: Path
    summary: dict
    final_normalized: tuple[float, ...]

    @property
    def name(self) -> str:
        return self.path.resolve().name


def load_run(path: Path) -> Run:
    """Read ``path/summary.json`` and the last evaluation of ``path/curves.csv``."""
    if not path.is_dir():
        raise StudioError(f"{path} is not a folder: give folders written by `studio simulate --out`")
    summary_path = path / SUMMARY
    if not summary_path.exists():
        raise StudioError(f"{path} has no {SUMMARY}: is it a `studio simulate --out` folder, and has the run finished?")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StudioError(f"{summary_path} is corrupt ({exc}); rerun `studio simulate` for that folder") from None
    missing = [key for key in _REQUIRED if not isinstance(summary, dict) or key not in summary]
    try:
        last = None if missing else summary["curve"][-1]["step"]
    except (IndexError, KeyError, TypeError):
        missing = ["curve points"]
    if missing:
        raise StudioError(f"{summary_path} lacks {', '.join(missing)}: not a `studio simulate` summary")
    try:  # per-seed returns, normalised as summary.json's curve is (curves.csv rounds its own column)
        with open(path / CURVES, newline="") as f:
            finals = tuple(normalize(float(row["return"]), summary) for row in csv.DictReader(f) if int(row["step"]) == last)
    except FileNotFoundError:
        raise StudioError(f"{path} has no {CURVES}; rerun `studio simulate` for that folder") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise StudioError(f"{path / CURVES} is corrupt ({exc!r}); rerun `studio simulate` for that folder") from None
    if len(finals) != len(summary["seeds"]):
        raise StudioError(
            f"{path / CURVES} has {len(finals)} rows at step {last}, "
            f"but {SUMMARY} names {len(summary['seeds'])} seeds: the two files are from different runs"
        )
    return Run(path=path, summary=summary, final_normalized=finals)


def load_runs(paths: list[Path], reference: Path | None = None) -> tuple[list[Run], Run | None]:
    """The runs and the --normalize-to run (which need not be among them); all of one env."""
    runs = [load_run(path) for path in paths]
    reference_run = load_run(reference) if reference is not None else None
    envs = sorted({run.summary["env"] for run in runs + ([reference_run] if reference_run else [])})
    if len(envs) > 1:
        raise StudioError(f"the runs are of different envs ({', '.join(envs)}): report one env at a time")
    if reference_run is not None:
        ref = reference_run.summary
        if abs(ref["final_return_mean"] - ref["random_return"]) < 1e-9:
            raise StudioError(f"--normalize-to {reference}: its final return equals the random return, nothing to normalise to")
    return runs, reference_run


def run_row(run: Run, reference: Run | None) -> dict:
    """The table's figures for one run (numbers; None where there is none)."""
    s = run.summary
    vs_reference = None
    if reference is not None:
        ref = reference.summary
        vs_reference = normalize(s["final_return_mean"], {"oracle_return": ref["final_return_mean"], "random_return": ref["random_return"]})
    return {
        "run": run.name,
        "env": s["env"],
        "method": s["method"],
        "arch": s["arch"],
        "seeds": len(s["seeds"]),
        "steps": s["steps"],
        "final_normalized_mean": s["final_normalized_mean"],
        "final_normalized_min": min(run.final_normalized),
        "final_normalized_max": max(run.final_normalized),
        "curve_normalized_mean": curve_mean(s),
        "final_return_mean": s["final_return_mean"],
        "feedback_steps_mean": s["feedback_steps_mean"],
        "steps_to_reach": steps_to_reach(s),
        "wall_minutes": s["wall_seconds"] / 60,
        "oracle_return": s["oracle_return"],
        "random_return": s["random_return"],
        "vs_reference": vs_reference,
    }


def _reached(step: int | None) -> str:
    return "never" if step is None else str(step)


def markdown_table(rows: list[dict], reference: Run | None, title: str) -> str:
    """The report's table with the formulas it uses above it."""
    lines = [
        f"# {title}",
        "",
        "normalised = (R - R_random) / (R_oracle - R_random) at the last evaluation: mean over seeds of the "
        "per-seed mean return, [min, max] over seeds; 0 = uniform-random policy, 1 = the oracle teacher.",
        "mean after step 0: the normalised mean averaged over every evaluation after step 0 (the area under the learning curve).",
        f"steps to {REACHED}: the first evaluation step whose normalised mean is >= {REACHED}.",
    ]
    if reference is not None:
        ref = reference.summary
        lines.append(
            f"vs {reference.name} = (R - R_random) / (R_ref - R_random): R = a run's final mean return, "
            f"R_ref = {ref['final_return_mean']:.1f} ({reference.name}'s), R_random = {ref['random_return']:.1f} "
            "(as the paper's Table I, which normalises to DAgger-Full)."
        )
    header = [
        "run",
        "method",
        "arch",
        "seeds",
        "steps",
        "final normalised [min, max]",
        "mean after step 0",
        "final return",
        "feedback steps",
        f"steps to {REACHED}",
        "wall min",
    ] + ([f"vs {reference.name}"] if reference else [])
    lines += ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [
            row["run"],
            row["method"],
            row["arch"],
            str(row["seeds"]),
            str(row["steps"]),
            f"{row['final_normalized_mean']:.3f} [{row['final_normalized_min']:.3f}, {row['final_normalized_max']:.3f}]",
            f"{row['curve_normalized_mean']:.3f}",
            f"{row['final_return_mean']:.1f}",
            f"{row['feedback_steps_mean']:.0f}",
            _reached(row["steps_to_reach"]),
            f"{row['wall_minutes']:.1f}",
        ]
        if reference is not None:
            cells.append(f"{row['vs_reference']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(out: Path, runs: list[Run], *, reference: Run | None = None, title: str | None = None) -> list[dict]:
    """curves.png, table.md, table.csv and report.json in ``out``; returns the rows."""
    out.mkdir(parents=True, exist_ok=True)
    title = title or f"{runs[0].summary['env']}: {len(runs)} runs with a simulated teacher"
    rows = [run_row(run, reference) for run in runs]
    kinds = [(run.summary["method"], run.summary["arch"]) for run in runs]
    names = [run.name for run in runs] if len(set(kinds)) < len(kinds) else None  # runs that share method and arch
    plot_curves(out / "curves.png", [run.summary for run in runs], title, names)
    (out / "table.md").write_text(markdown_table(rows, reference, title))
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in rows:
            writer.writerow([_reached(row[key]) if key == "steps_to_reach" else row[key] for key in COLUMNS])
    (out / "report.json").write_text(
        json.dumps(
            {
                "title": title,
                "runs": [str(run.path) for run in runs],
                "reference": str(reference.path) if reference else None,
                "formulas": {
                    "normalized": "(R - R_random) / (R_oracle - R_random)",
                    "vs_reference": "(R - R_random) / (R_ref - R_random), R_ref and R_random of the reference run",
                    "curve_normalized_mean": "mean of normalized_mean over the evaluations after step 0",
                    "steps_to_reach": f"first evaluation step with normalized_mean >= {REACHED}; null: never",
                },
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    return rows
