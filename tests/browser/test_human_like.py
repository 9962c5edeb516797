"""benchmarks/human_like.py end to end, tiny: its keys reach the session through the page, each
press lands at least the reaction time after the state it judged, and --error-prob 1 presses the
wrong way. Judged from the session's own records (events.jsonl, the step chunks), with the oracle
recomputed here on the recorded true state."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import CHROMIUM

from studio.sessions.catalog import read_events
from studio.sessions.folder import read_columns
from studio.teachers.mirror import MirrorEnv
from studio.teachers.oracles import pendulum_oracle

ROOT = Path(__file__).resolve().parents[2]
REACTION_MS = 400
HOLD_MS = 200


def test_human_like_presses_reach_the_session_late_and_the_wrong_way(tmp_path):
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium (apt-get install chromium)")
    out = tmp_path / "run"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "human_like.py"),
            "--steps",
            "200",
            "--no-eval",
            "--reaction-ms",
            str(REACTION_MS),
            "--hold-ms",
            str(HOLD_MS),
            "--error-prob",
            "1",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads((out / "summary.json").read_text())
    presses = [json.loads(line) for line in (out / "presses.jsonl").read_text().splitlines()]
    folder, client = Path(summary["session"]), summary["browser_client"]
    assert client.startswith("browser:tab-") and summary["session_status"] == "complete"
    assert len(presses) == summary["presses"] >= 3, summary

    # the presses reached the session from the page: press and release events of its tab, keyboard
    events = read_events(folder)
    pressed = [e for e in events if e["type"] == "press" and e["client"] == client]
    released = [e for e in events if e["type"] == "release" and e["client"] == client]
    assert len(pressed) == len(released) == len(presses)
    assert all(e["source"] == "keyboard" for e in pressed)
    assert [e["control"] for e in pressed] == [p["key"] for p in presses]
    # each held at least --hold-ms, by the browser's own event times
    assert all(r["t_client"] - p["t_client"] >= HOLD_MS - 1 for p, r in zip(pressed, released))

    columns = read_columns(folder, ("step", "wall", "h", "client", "state", "agent_action"))
    row = {int(step): i for i, step in enumerate(columns["step"])}
    by_page = columns["client"] == client
    assert by_page.sum() >= len(presses) and np.all(np.abs(columns["h"][by_page]) == 1)

    applied: dict = {}
    for e in events:
        if e["type"] == "applied" and e["client"] == client and e["used"]:
            applied.setdefault((e["control"], e["t_client"]), []).append(e["step"])
    mirror = MirrorEnv("pendulum")
    lags = []
    for press, event in zip(presses, pressed):
        landed = sorted(applied[(event["control"], event["t_client"])])
        first, judged = row[landed[0]], row[press["judged_step"]]
        # it landed --reaction-ms or more after the step whose state it judged began
        lag = columns["wall"][first] - columns["wall"][judged]
        assert lag >= REACTION_MS / 1000, (press, landed, lag)
        lags.append(lag)
        # the wrong way: against the oracle on the judged step's recorded state and agent action
        mirror.set_state(columns["state"][judged])
        gap = float(mirror.normalize_action(pendulum_oracle(mirror.env))[0]) - float(columns["agent_action"][judged][0])
        assert abs(gap) > 0.1 and press["direction"] == -np.sign(gap) and press["wrong"], (press, gap)
        sign = 1 if event["control"] == "ArrowRight" else -1
        assert sign == press["direction"] and all(columns["h"][row[s]][0] == sign for s in landed)
    assert np.median(lags) < REACTION_MS / 1000 + 0.5, lags  # late by the reaction time, not stale
    mirror.close()
