"""`studio report --study NAME`: a study's figures, tables and tidy CSVs from its participants'
progress files and their recorded sessions.

    OUT/report.md        the summary: participants, orders, success, feedback, NASA-TLX, preference
    OUT/curves.png       return per episode per condition across participants (mean, min-max band;
                         the paper's Fig. 5)
    OUT/success.png      share of participants whose episode succeeded, per episode and condition
    OUT/tlx.png          NASA-TLX per scale and condition (mean, and each participant's answer)
    OUT/episodes.csv     one row per episode of a teaching session
    OUT/answers.csv      one row per questionnaire answer (form, NASA-TLX, preference)

Success ("the task is solved in this episode"), defined on the recorded true state:
    pendulum     balanced: |theta| < BALANCE_ANGLE for the episode's last BALANCE_SECONDS
    mountaincar  the car reached the flag (position >= 0.45) within the episode
    carracing    at least 95 % of the track's tiles visited by the episode's end
Sessions that crashed count as far as they were recorded.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from studio.errors import StudioError
from studio.sessions.catalog import SessionNotFound, read_columns, read_episode_rows, read_metadata, session_folder
from studio.study.config import Study
from studio.study.protocol import participants_progress

BALANCE_ANGLE = 0.3  # radians from upright (about 17 degrees)
BALANCE_SECONDS = 5.0
GOAL_POSITION = 0.45
TRACK_SHARE = 0.95


def episode_success(env: str, states: np.ndarray, hz: float) -> bool | None:
    """Whether one episode's recorded true states (T, S) solve the task (None: no definition for env)."""
    if not len(states):
        return False
    if env == "pendulum":
        last = states[-max(1, int(round(BALANCE_SECONDS * hz))):]
        angle = np.abs((last[:, 0] + math.pi) % (2 * math.pi) - math.pi)
        return bool(len(states) >= BALANCE_SECONDS * hz and np.all(angle < BALANCE_ANGLE))
    if env == "mountaincar":
        return bool(np.any(states[:, 0] >= GOAL_POSITION))
    if env == "carracing":
        return bool(states[-1, 7] >= TRACK_SHARE)
    return None


def _session_episodes(folder: Path, env: str, hz: float) -> list[dict]:
    rows = read_episode_rows(folder)
    columns = read_columns(folder, ("episode", "state"))
    out = []
    for row in rows:
        states = columns["state"][columns["episode"] == row["episode"]] if len(columns["episode"]) else np.zeros((0, 1))
        out.append({**row, "success": episode_success(env, states, hz)})
    return out


def collect(study: Study, studies: Path, sessions: Path) -> dict:
    """Everything the report shows, as plain rows."""
    episodes, answers, problems = [], [], []
    people = participants_progress(studies, study)
    for protocol in people:
        state, pid = protocol.state, protocol.participant
        if state.get("form"):
            answers += [{"participant": pid, "questionnaire": "form", "condition": "", "item": k, "value": v}
                        for k, v in state["form"].items()]
        for position, condition in enumerate(state["conditions"], start=1):
            method = condition["method"]
            if condition.get("tlx"):
                answers += [{"participant": pid, "questionnaire": "tlx", "condition": method, "item": k, "value": v}
                            for k, v in condition["tlx"].items()]
            session_id = condition["sessions"].get("teach")
            if session_id is None:
                continue
            try:
                folder = session_folder(sessions, session_id)
                hz = float(read_metadata(folder).get("config", {}).get("hz", 20.0))
            except (SessionNotFound, StudioError) as exc:
                problems.append(f"{pid} {method}: {exc}")
                continue
            training = [e for e in _session_episodes(folder, study.env, hz) if not e["eval"]]
            for number, episode in enumerate(training, start=1):
                episodes.append({"participant": pid, "condition": method, "position": position, "session": session_id,
                                 "episode": number, "return": episode["return"], "length": episode["length"],
                                 "feedback_steps": episode["feedback_steps"], "success": episode["success"]})
        if state.get("preference"):
            answers += [{"participant": pid, "questionnaire": "preference", "condition": "", "item": "choice",
                         "value": state["preference"]["choice"]},
                        {"participant": pid, "questionnaire": "preference", "condition": "", "item": "reason",
                         "value": state["preference"]["reason"]}]
    return {"participants": people, "episodes": episodes, "answers": answers, "problems": problems}


def _write_csv(path: Path, rows: list[dict], fields: list[str]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def write_study_report(study: Study, studies: Path, sessions: Path, out: Path) -> dict:
    """Write the report folder; returns the summary figures it shows."""
    data = collect(study, studies, sessions)
    if not data["participants"]:
        raise StudioError(f"study {study.name!r}: no participant has started yet (nothing to report)")
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / "episodes.csv", data["episodes"],
               ["participant", "condition", "position", "session", "episode", "return", "length", "feedback_steps", "success"])
    _write_csv(out / "answers.csv", data["answers"], ["participant", "questionnaire", "condition", "item", "value"])
    summary = _summary(study, data)
    _plot_curves(out / "curves.png", study, data["episodes"], "return", "return per episode")
    _plot_curves(out / "success.png", study, data["episodes"], "success", "share of participants succeeding")
    _plot_tlx(out / "tlx.png", study, data["answers"])
    (out / "report.md").write_text(_markdown(study, data, summary))
    return summary


def _summary(study: Study, data: dict) -> dict:
    per_condition = {}
    for method in study.conditions:
        rows = [e for e in data["episodes"] if e["condition"] == method]
        people = sorted({e["participant"] for e in rows})
        last = [max((e for e in rows if e["participant"] == p), key=lambda e: e["episode"]) for p in people]
        feedback = [sum(e["feedback_steps"] for e in rows if e["participant"] == p) for p in people]
        tlx = [a for a in data["answers"] if a["questionnaire"] == "tlx" and a["condition"] == method]
        raw = {}
        for a in tlx:
            raw.setdefault(a["participant"], []).append(a["value"])
        per_condition[method] = {
            "participants": len(people),
            "succeeded_at_the_end": sum(1 for e in last if e["success"]),
            "feedback_steps_mean": float(np.mean(feedback)) if feedback else None,
            "raw_tlx_mean": float(np.mean([np.mean(v) for v in raw.values()])) if raw else None,
        }
    choices = [a["value"] for a in data["answers"] if a["questionnaire"] == "preference" and a["item"] == "choice"]
    return {"conditions": per_condition, "preference": {m: choices.count(m) for m in study.conditions},
            "participants": len(data["participants"]), "finished": sum(p.done for p in data["participants"]),
            "problems": data["problems"]}


def _plot_curves(path: Path, study: Study, episodes: list[dict], field: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for method in study.conditions:
        rows = [e for e in episodes if e["condition"] == method and e[field] is not None]
        if not rows:
            continue
        numbers = sorted({e["episode"] for e in rows})
        values = [[float(e[field]) for e in rows if e["episode"] == n] for n in numbers]
        mean = [np.mean(v) for v in values]
        ax.plot(numbers, mean, lw=2, label=f"{method} ({len({e['participant'] for e in rows})} participants)")
        if field == "return":
            ax.fill_between(numbers, [min(v) for v in values], [max(v) for v in values], alpha=0.25)
    ax.set_xlabel("episode")
    ax.set_ylabel(title)
    ax.set_title(f"{study.name}: {title} ({study.env})")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_tlx(path: Path, study: Study, answers: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scales = [s["id"] for s in study.tlx]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    width = 0.8 / len(study.conditions)
    for k, method in enumerate(study.conditions):
        for i, scale in enumerate(scales):
            values = [a["value"] for a in answers if a["questionnaire"] == "tlx" and a["condition"] == method and a["item"] == scale]
            x = i + (k - (len(study.conditions) - 1) / 2) * width
            if values:
                ax.bar(x, np.mean(values), width, color=f"C{k}", alpha=0.7, label=method if i == 0 else None)
                ax.scatter([x] * len(values), values, color="black", s=8, zorder=3)
    ax.set_xticks(range(len(scales)), scales)
    ax.set_ylim(0, 100)
    ax.set_ylabel("NASA-TLX (0-100, lower is better)")
    ax.set_title(f"{study.name}: workload per condition")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no NASA-TLX answers yet", transform=ax.transAxes, ha="center", color="#868e96")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _markdown(study: Study, data: dict, summary: dict) -> str:
    lines = [f"# Study {study.name}", "",
             f"{study.env}; conditions {', '.join(study.conditions)}; {study.time_limit_s:g} s of teaching each; "
             f"{summary['participants']} participants started, {summary['finished']} finished.", "",
             "| participant | order | phase |", "|---|---|---|"]
    lines += [f"| {p.participant} | {' -> '.join(p.order)} | {p.phase} |" for p in data["participants"]]
    lines += ["", "| condition | participants | succeeded in their last episode | feedback steps (mean) | raw TLX (mean) | preferred by |",
              "|---|---|---|---|---|---|"]
    for method, figures in summary["conditions"].items():
        feedback = "-" if figures["feedback_steps_mean"] is None else f"{figures['feedback_steps_mean']:.0f}"
        tlx = "-" if figures["raw_tlx_mean"] is None else f"{figures['raw_tlx_mean']:.1f}"
        lines.append(f"| {method} | {figures['participants']} | {figures['succeeded_at_the_end']} | {feedback} | {tlx} | "
                     f"{summary['preference'].get(method, 0)} |")
    lines += ["", "![return per episode](curves.png)", "", "![success](success.png)", "", "![NASA-TLX](tlx.png)", "",
              f"Success: {_SUCCESS.get(study.env, 'not defined for this env')}.",
              "Tidy data: episodes.csv (one row per episode), answers.csv (one row per questionnaire answer)."]
    if summary["problems"]:
        lines += ["", "Problems:"] + [f"- {p}" for p in summary["problems"]]
    return "\n".join(lines) + "\n"


_SUCCESS = {
    "pendulum": f"balanced, |theta| < {BALANCE_ANGLE} rad for the episode's last {BALANCE_SECONDS:g} s",
    "mountaincar": f"the car reached the flag (position >= {GOAL_POSITION})",
    "carracing": f"at least {TRACK_SHARE:.0%} of the track's tiles visited",
}
