"""`studio report --study NAME`: a study's figures, tables and tidy CSVs from its participants'
progress files and their recorded sessions.

    OUT/report.md        the summary: participants, orders, success, feedback, NASA-TLX, preference,
                         the paired statistics (stats.py) and who withdrew
    OUT/curves.png       return per episode per condition across participants (mean, min-max band;
                         the paper's Fig. 5)
    OUT/participants.png each participant's learning curves, one panel each, both conditions
    OUT/success.png      share of participants whose episode succeeded, per episode and condition
    OUT/tlx.png          NASA-TLX per scale and condition (mean, and each participant's answer)
    OUT/episodes.csv     one row per episode of a teaching session
    OUT/answers.csv      one row per questionnaire answer (form, NASA-TLX, preference)
    OUT/statistics.csv   one row per test: measure, n, medians, W, p, Holm's p, effect size

Only the participants count: pilot runs (studies/NAME/pilot) are left out, and reported on their
own, marked as such, with ``pilot=True``. A withdrawn participant's data is gone; the report says
that they withdrew. Each teaching session's recorded settings are checked against what the study
file pins; a difference is listed as a problem.

The statistics compare the two conditions per participant on the *final* return and success: the
mean over a teaching session's last FINAL_EPISODES training episodes (the last minute at 20-s
episodes), less noisy than the last episode alone.

Success ("the task is solved in this episode"), defined on the recorded true state:
    pendulum     balanced: |theta| < BALANCE_ANGLE for the episode's last BALANCE_SECONDS
    mountaincar  the car reached the flag (position >= 0.45) within the episode
    carracing    at least 95 % of the track's tiles visited by the episode's end
    lunarlander  landed on the pad: both legs on the ground at the episode's end, between the flags
                 (|x| <= PAD_HALF_WIDTH; the -pad and -full frames alike)
Sessions that crashed count as far as they were recorded.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from studio.core.config import task_of
from studio.core.errors import StudioError
from studio.runtime.milestones import BALANCE_ANGLE, BALANCE_SECONDS, GOAL_POSITION  # the page's sign reads the same
from studio.sessions.catalog import SessionNotFound, read_episode_rows, read_metadata, session_folder
from studio.sessions.folder import read_columns
from studio.study.config import Study
from studio.study.protocol import participants_progress, progress_path

TRACK_SHARE = 0.95
PAD_HALF_WIDTH = 0.2  # the lander's pad, between its flags, in the state's x units (-1 and +1 are the picture's edges)
LUNARLANDER_TASKS = ("lunarlander", "lunarlander-pad", "lunarlander-full")  # studio.envs.lunarlander.TASKS, without gymnasium
FINAL_EPISODES = 3


def episode_success(env: str, states: np.ndarray, hz: float) -> bool | None:
    """Whether one episode's recorded true states (T, S) solve the task (None: no definition for env)."""
    if not len(states):
        return False
    env = task_of(env)
    if env == "pendulum":
        last = states[-max(1, int(round(BALANCE_SECONDS * hz))) :]
        angle = np.abs((last[:, 0] + math.pi) % (2 * math.pi) - math.pi)
        return bool(len(states) >= BALANCE_SECONDS * hz and np.all(angle < BALANCE_ANGLE))
    if env == "mountaincar":
        return bool(np.any(states[:, 0] >= GOAL_POSITION))
    if env == "carracing":
        return bool(states[-1, 7] >= TRACK_SHARE)
    if env in LUNARLANDER_TASKS:  # the state: x, y, vx, vy, angle, angular velocity, the legs' contacts
        return bool(states[-1, 6] and states[-1, 7] and abs(states[-1, 0]) <= PAD_HALF_WIDTH)
    return None


def _session_episodes(folder: Path, env: str, hz: float) -> list[dict]:
    rows = read_episode_rows(folder)
    columns = read_columns(folder, ("episode", "state"))
    out = []
    for row in rows:
        states = columns["state"][columns["episode"] == row["episode"]] if len(columns["episode"]) else np.zeros((0, 1))
        out.append({**row, "success": episode_success(env, states, hz)})
    return out


def collect(study: Study, studies: Path, sessions: Path, *, pilot: bool = False) -> dict:
    """Everything the report shows, as plain rows (``pilot``: the pilot runs instead of the participants)."""
    from studio.study.withdraw import read_withdrawals

    episodes, answers, problems = [], [], []
    people = participants_progress(studies, study, pilot=pilot)
    for protocol in people:
        state, pid = protocol.state, protocol.participant
        if state.get("form"):
            answers += [
                {"participant": pid, "questionnaire": "form", "condition": "", "item": k, "value": v} for k, v in state["form"].items()
            ]
        for position, condition in enumerate(state["conditions"], start=1):
            method = condition["method"]
            if condition.get("tlx"):
                answers += [
                    {"participant": pid, "questionnaire": "tlx", "condition": method, "item": k, "value": v}
                    for k, v in condition["tlx"].items()
                ]
            session_id = condition["sessions"].get("teach")
            if session_id is None:
                continue
            try:
                folder = session_folder(sessions, session_id)
                config = read_metadata(folder).get("config", {})
                hz = float(config.get("hz", 20.0))
            except (SessionNotFound, StudioError) as exc:
                problems.append(f"{pid} {method}: {exc}")
                continue
            differ = settings_differences(study, pid, config)
            if differ:
                problems.append(f"{pid} {method}: session {session_id} ran with {', '.join(differ)}")
            training = [e for e in _session_episodes(folder, study.env, hz) if not e["eval"]]
            for number, episode in enumerate(training, start=1):
                episodes.append(
                    {
                        "participant": pid,
                        "condition": method,
                        "position": position,
                        "session": session_id,
                        "episode": number,
                        "return": episode["return"],
                        "length": episode["length"],
                        "feedback_steps": episode["feedback_steps"],
                        "success": episode["success"],
                    }
                )
        if state.get("preference"):
            answers += [
                {
                    "participant": pid,
                    "questionnaire": "preference",
                    "condition": "",
                    "item": "choice",
                    "value": state["preference"]["choice"],
                },
                {
                    "participant": pid,
                    "questionnaire": "preference",
                    "condition": "",
                    "item": "reason",
                    "value": state["preference"]["reason"],
                },
            ]
    withdrawn = [] if pilot else sorted(read_withdrawals(studies, study).values(), key=lambda r: r["participant"])
    pilot_runs = 0 if pilot else sum(progress_path(studies, study, pid, pilot=True).exists() for pid in study.participants)
    return {
        "participants": people,
        "episodes": episodes,
        "answers": answers,
        "problems": problems,
        "withdrawn": withdrawn,
        "pilot": pilot,
        "pilot_runs": pilot_runs,
    }


def settings_differences(study: Study, participant: str, config: dict) -> list[str]:
    """What a session's recorded config (session.json) has other than the study pins (keys it lacks are skipped)."""
    model, world, dcoach = config.get("model") or {}, config.get("world_model") or {}, config.get("dcoach") or {}
    recorded = {
        "arch": model.get("arch"),
        "precision": model.get("precision"),
        "hz": config.get("hz"),
        "seed": config.get("seed"),
        "episode_steps": config.get("episode_steps"),
        "wm_updates_per_step": world.get("updates_per_step"),
        "feature_refresh": world.get("feature_refresh"),
        "policy_share": world.get("policy_share"),
        "wm_floor": world.get("wm_floor"),
        "credit_steps": dcoach.get("credit_steps"),
        "reaction_steps": dcoach.get("reaction_steps", 0),  # a config's dict leaves it out at 0 (config.LATER_SETTINGS)
        "press_reaction": config.get("press_reaction"),
        "rest_after": world.get("rest_after", 0),  # a config's dict leaves it out at 0 (config.LATER_SETTINGS)
    }
    present = {
        "arch": "arch" in model,
        "precision": "precision" in model,
        "hz": "hz" in config,
        "seed": "seed" in config,
        "episode_steps": "episode_steps" in config,
        "wm_updates_per_step": "updates_per_step" in world,
        "feature_refresh": "feature_refresh" in world,
        "policy_share": "policy_share" in world,
        "wm_floor": "wm_floor" in world,
        "credit_steps": "credit_steps" in dcoach,
        "reaction_steps": bool(dcoach),
        "press_reaction": "press_reaction" in config,
        "rest_after": bool(world),
    }
    pinned = study.pinned(participant)
    return [f"{key} {recorded[key]!r} (the study pins {pinned[key]!r})" for key in pinned if present[key] and recorded[key] != pinned[key]]


def _write_csv(path: Path, rows: list[dict], fields: list[str]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def write_study_report(study: Study, studies: Path, sessions: Path, out: Path, *, pilot: bool = False) -> dict:
    """Write the report folder; returns the summary figures it shows. ``pilot``: report the pilot runs
    (their sessions are under studies/NAME/pilot/sessions), marked as such, instead of the participants."""
    data = collect(study, studies, sessions, pilot=pilot)
    if not data["participants"] and not data["withdrawn"]:
        what = "no pilot run has started yet" if pilot else "no participant has started yet"
        raise StudioError(f"study {study.name!r}: {what} (nothing to report)")
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(
        out / "episodes.csv",
        data["episodes"],
        ["participant", "condition", "position", "session", "episode", "return", "length", "feedback_steps", "success"],
    )
    _write_csv(out / "answers.csv", data["answers"], ["participant", "questionnaire", "condition", "item", "value"])
    summary = _summary(study, data)
    statistics = summary["statistics"]
    rows = (
        []
        if statistics is None
        else [{"comparison": "conditions", **r} for r in statistics["paired"]] + [{"comparison": "order", **r} for r in statistics["order"]]
    )
    _write_csv(
        out / "statistics.csv",
        rows,
        ["comparison", "measure", "n", "n_nonzero", "median_a", "median_b", "median_difference", "statistic", "p", "p_holm", "r"],
    )
    _plot_curves(out / "curves.png", study, data["episodes"], "return", "return per episode")
    _plot_participants(out / "participants.png", study, data)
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
    answered = [c for p in data["participants"] for c in p.state["conditions"] if c.get("tlx")]
    return {
        "conditions": per_condition,
        "preference": {m: choices.count(m) for m in study.conditions},
        "participants": len(data["participants"]),
        "finished": sum(p.done for p in data["participants"]),
        "problems": data["problems"],
        "statistics": statistics(study, data),
        "withdrawn": [r["participant"] for r in data["withdrawn"]],
        "pilot": data["pilot"],
        "pilot_runs": data["pilot_runs"],
        "tlx_moved": {"answers": len(answered), "every_slider_moved": sum(bool(c.get("tlx_moved")) for c in answered)},
    }


def final_values(study: Study, data: dict) -> dict:
    """participant -> condition -> {"position", "final_return", "final_success", each NASA-TLX scale, "raw_tlx"}
    (a key is missing where that participant has no such value)."""
    values: dict[str, dict[str, dict]] = {}
    for protocol in data["participants"]:
        values[protocol.participant] = {m: {"position": protocol.order.index(m) + 1} for m in protocol.order}
    for (pid, method), rows in _group(data["episodes"], ("participant", "condition")).items():
        last = sorted(rows, key=lambda e: e["episode"])[-FINAL_EPISODES:]
        entry = values[pid][method]
        entry["final_return"] = float(np.mean([e["return"] for e in last]))
        successes = [e["success"] for e in last if e["success"] is not None]
        if successes:
            entry["final_success"] = float(np.mean(successes))
    for (pid, method), rows in _group([a for a in data["answers"] if a["questionnaire"] == "tlx"], ("participant", "condition")).items():
        entry = values[pid][method]
        entry.update({a["item"]: float(a["value"]) for a in rows})
        if len(rows) == len(study.tlx):
            entry["raw_tlx"] = float(np.mean([a["value"] for a in rows]))
    return values


def _group(rows: list[dict], keys: tuple[str, ...]) -> dict:
    groups: dict = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    return groups


def _measures(study: Study) -> list[tuple[str, str]]:
    return [(s["id"], f"NASA-TLX {s['id']}") for s in study.tlx] + [
        ("raw_tlx", "raw TLX (mean of the six)"),
        ("final_return", f"final return (last {FINAL_EPISODES} episodes)"),
        ("final_success", f"final success (share of the last {FINAL_EPISODES} episodes)"),
    ]


def statistics(study: Study, data: dict) -> dict | None:
    """The paired comparisons of a two-condition study (None with another number of conditions)."""
    from studio.study import stats

    if len(study.conditions) != 2:
        return None
    a, b = study.conditions
    values = final_values(study, data)
    paired = []
    for key, label in _measures(study):
        both = [p for p, v in values.items() if key in v[a] and key in v[b]]
        paired.append(stats.wilcoxon_paired(label, [values[p][a][key] for p in both], [values[p][b][key] for p in both]))
    paired = stats.with_holm(paired)
    order = []
    for key, label in (("final_return", f"final return (last {FINAL_EPISODES} episodes)"), ("raw_tlx", "raw TLX")):
        first, second = [], []
        for v in values.values():
            by_position = {entry["position"]: entry[key] for entry in v.values() if key in entry}
            if 1 in by_position and 2 in by_position:
                first.append(by_position[1])
                second.append(by_position[2])
        order.append(stats.wilcoxon_paired(label, first, second))
    choices = [c for c in (p.state.get("preference") or {} for p in data["participants"]) if c.get("choice")]
    k = sum(c["choice"] == a for c in choices)
    n = max([r.n for r in paired] + [0])
    return {
        "conditions": [a, b],
        "paired": [r.to_dict() for r in paired],
        "order": [r.to_dict() for r in order],
        "preference": {"n": len(choices), a: k, b: len(choices) - k, "p": stats.binomial_p(k, len(choices))},
        "n": n,
        "limits": stats.limits_sentence(n),
    }


def _plot_participants(path: Path, study: Study, data: dict) -> None:
    """Each participant's return per episode, one panel each, every condition in it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    people = [p for p in data["participants"] if any(e["participant"] == p.participant for e in data["episodes"])]
    columns = max(1, min(4, len(people)))
    rows = max(1, math.ceil(len(people) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 2.6 * rows), dpi=110, squeeze=False, sharey=True)
    for ax in axes.flat[len(people) :]:
        ax.axis("off")
    if not people:
        axes[0, 0].text(0.5, 0.5, "no teaching sessions yet", ha="center", color="#868e96")
    colours = {m: f"C{k}" for k, m in enumerate(study.conditions)}
    for ax, protocol in zip(axes.flat, people):
        for method in protocol.order:
            rows_ = sorted(
                (e for e in data["episodes"] if e["participant"] == protocol.participant and e["condition"] == method),
                key=lambda e: e["episode"],
            )
            if rows_:
                ax.plot(
                    [e["episode"] for e in rows_],
                    [e["return"] for e in rows_],
                    color=colours[method],
                    lw=1.6,
                    label=f"{protocol.order.index(method) + 1}. {method}",
                )
        ax.set_title(protocol.participant, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"{study.name}: return per episode, each participant ({study.env})", fontsize=10)
    fig.supxlabel("episode", fontsize=9)
    fig.supylabel("return", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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
    title = f"# Study {study.name}" + (f": PILOT runs (studies/{study.name}/pilot; not participants)" if data["pilot"] else "")
    who = "pilot runs" if data["pilot"] else "participants"
    lines = [
        title,
        "",
        f"{study.env}; conditions {', '.join(study.conditions)}; {study.time_limit_s:g} s of teaching each; "
        f"{summary['participants']} {who} started, {summary['finished']} finished"
        + (f", {len(data['withdrawn'])} withdrew" if data["withdrawn"] else "")
        + ".",
        "",
        "| participant | order | phase |",
        "|---|---|---|",
    ]
    rows = [(p.participant, f"| {p.participant} | {' -> '.join(p.order)} | {p.phase} |") for p in data["participants"]]
    rows += [
        (
            r["participant"],
            f"| {r['participant']} | {' -> '.join(study.participants.get(r['participant'], ()))} | "
            f"withdrawn {r.get('withdrawn_at_utc', '')} |",
        )
        for r in data["withdrawn"]
    ]
    lines += [row for _, row in sorted(rows)]
    lines += [
        "",
        "| condition | participants | succeeded in their last episode | feedback steps (mean) | raw TLX (mean) | preferred by |",
        "|---|---|---|---|---|---|",
    ]
    for method, figures in summary["conditions"].items():
        feedback = "-" if figures["feedback_steps_mean"] is None else f"{figures['feedback_steps_mean']:.0f}"
        tlx = "-" if figures["raw_tlx_mean"] is None else f"{figures['raw_tlx_mean']:.1f}"
        lines.append(
            f"| {method} | {figures['participants']} | {figures['succeeded_at_the_end']} | {feedback} | {tlx} | "
            f"{summary['preference'].get(method, 0)} |"
        )
    if summary["statistics"] is not None:
        lines += [""] + _statistics_markdown(summary["statistics"])
    moved = summary["tlx_moved"]
    if moved["answers"]:
        lines += [
            "",
            f"NASA-TLX: {moved['every_slider_moved']} of {moved['answers']} answers record that every slider was "
            "moved (the page asks for it); the others came over the API, which does not record it.",
        ]
    lines += [
        "",
        "![return per episode](curves.png)",
        "",
        "![each participant](participants.png)",
        "",
        "![success](success.png)",
        "",
        "![NASA-TLX](tlx.png)",
        "",
        f"Success: {_SUCCESS.get(study.env, 'not defined for this env')}.",
        "Tidy data: episodes.csv (one row per episode), answers.csv (one row per questionnaire answer), statistics.csv (one row per test).",
    ]
    if data["withdrawn"]:
        lines += [
            "",
            "Withdrawn on request (their sessions and answers were deleted; only the id and the time are kept): "
            + ", ".join(f"{r['participant']} ({r.get('withdrawn_at_utc', '')})" for r in data["withdrawn"])
            + ".",
        ]
    if data["pilot_runs"]:
        lines += [
            "",
            f"{data['pilot_runs']} pilot run(s) in studies/{study.name}/pilot are not in this report "
            f"(`studio report --study {study.name} --pilot`).",
        ]
    if summary["problems"]:
        lines += ["", "Problems:"] + [f"- {p}" for p in summary["problems"]]
    return "\n".join(lines) + "\n"


def _number(value, digits: int | None = None) -> str:
    """'-' for None; ``digits`` decimals, or three significant digits (whole numbers from 1000)."""
    if value is None:
        return "-"
    if digits is not None:
        return f"{value:.{digits}f}"
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def _p(value) -> str:
    return "-" if value is None else f"{value:.4f}"


def _statistics_markdown(statistics: dict) -> list[str]:
    a, b = statistics["conditions"]
    lines = [
        f"## Statistics: {a} against {b}, paired per participant",
        "",
        f"| measure | n | median {a} | median {b} | median difference | W | p | p (Holm) | r |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in statistics["paired"]:
        lines.append(
            f"| {r['measure']} | {r['n']} | {_number(r['median_a'])} | {_number(r['median_b'])} | "
            f"{_number(r['median_difference'])} | {_number(r['statistic'])} | {_p(r['p'])} | {_p(r['p_holm'])} | "
            f"{_number(r['r'], 2)} |"
        )
    lines += [
        "",
        f"Wilcoxon signed-rank tests, two-sided, exact over every sign flip, ties included; n: participants with "
        f"both values (a zero difference counts in n but drops out of the test); r is the matched-pairs rank-biserial correlation, positive when {a} is higher "
        "(NASA-TLX: higher is more workload; its performance scale runs from perfect to failure). Holm's adjustment "
        "is across the rows of this table.",
    ]
    pref = statistics["preference"]
    if pref["n"]:
        lines += [
            "",
            f"Preference: {pref[a]} of {pref['n']} chose {a}, {pref[b]} chose {b}; exact binomial test against "
            f"1/2, two-sided p = {_p(pref['p'])}.",
        ]
    lines += [
        "",
        "Order (first session against second, whatever the condition; a learning or fatigue effect):",
        "",
        "| measure | n | median first | median second | median difference | W | p | r |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in statistics["order"]:
        lines.append(
            f"| {r['measure']} | {r['n']} | {_number(r['median_a'])} | {_number(r['median_b'])} | "
            f"{_number(r['median_difference'])} | {_number(r['statistic'])} | {_p(r['p'])} | {_number(r['r'], 2)} |"
        )
    lines += ["", f"What {statistics['n']} participants can show: {statistics['limits']}"]
    return lines


_SUCCESS = {
    "pendulum": f"balanced, |theta| < {BALANCE_ANGLE} rad for the episode's last {BALANCE_SECONDS:g} s",
    "mountaincar": f"the car reached the flag (position >= {GOAL_POSITION})",
    "carracing": f"at least {TRACK_SHARE:.0%} of the track's tiles visited",
}
