"""The study file: counterbalanced orders, pseudonymous ids, and clear errors for a broken file."""

import copy
import json
import subprocess
import sys
from collections import Counter
from itertools import permutations

import pytest

from studio.errors import StudioError
from studio.study.config import counterbalanced_orders, load_study, new_study, validate, write_study


def _study(**values):
    options = dict(participants=8, conditions=("dcoach", "hg_dagger"), env="pendulum", time_limit_s=500,
                   practice_s=60, episode_seconds=20)
    options.update(values)
    return new_study("pilot", **options)


def test_two_conditions_alternate_ab_ba_evenly():
    study = _study()
    assert list(study.participants) == [f"P{i:02d}" for i in range(1, 9)]
    orders = list(study.participants.values())
    assert Counter(orders) == {("dcoach", "hg_dagger"): 4, ("hg_dagger", "dcoach"): 4}
    assert orders[0] != orders[1]  # alternating, so any prefix of the participants stays balanced


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_more_conditions_follow_a_balanced_latin_square(n):
    conditions = tuple("abcdef"[:n])
    rows = counterbalanced_orders(conditions, n if n % 2 == 0 else 2 * n)
    assert all(sorted(row) == list(conditions) for row in rows)
    for position in range(n):  # each condition in each position equally often
        assert len(set(Counter(row[position] for row in rows).values())) == 1
    follows = Counter((row[k], row[k + 1]) for row in rows for k in range(n - 1))
    assert set(follows) == {pair for pair in permutations(conditions, 2)}  # each follows each other ...
    assert len(set(follows.values())) == 1  # ... equally often


def test_the_study_file_round_trips_and_holds_no_personal_data(tmp_path):
    study = _study()
    path = write_study(tmp_path, study)
    assert path == tmp_path / "pilot" / "study.json"
    assert load_study(tmp_path, "pilot") == study
    data = json.loads(path.read_text())
    assert [p["id"] for p in data["participants"]] == list(study.participants)
    assert set(data) == {"name", "version", "env", "conditions", "time_limit_s", "practice_s", "episode_seconds",
                         "settings", "consent", "form", "tlx", "participants"}
    assert data["version"] == 2 and data["settings"] == {"arch": "full", "precision": "auto", "hz": 20.0,
                                                         "wm_updates_per_step": None, "feature_refresh": 20, "policy_share": 0.6}
    assert {p["seed"] for p in data["participants"]} == {0}  # everyone the same network and episodes by default
    assert [s["id"] for s in data["tlx"]] == ["mental", "physical", "temporal", "performance", "effort", "frustration"]
    with pytest.raises(StudioError, match="exists already"):
        write_study(tmp_path, study)


BROKEN = [
    (lambda d: d.pop("env"), "missing field"),
    (lambda d: d.update(colour="red"), "unknown field"),
    (lambda d: d.update(env="chess"), "env must be one of"),
    (lambda d: d.update(conditions=["dcoach", "dcoach"]), "conditions must be distinct"),
    (lambda d: d.update(conditions=["dagger"]), "conditions must be distinct"),
    (lambda d: d.update(time_limit_s="long"), "time_limit_s must be"),
    (lambda d: d.update(practice_s=-1), "practice_s must be"),
    (lambda d: d["consent"].update(text=""), "consent must be"),
    (lambda d: d["form"].append({"id": "age_range", "label": "again", "type": "text"}), "unique id"),
    (lambda d: d["form"].append({"id": "Name", "label": "Your name", "type": "text"}), "unique id"),
    (lambda d: d["form"][0].update(type="slider"), "type must be"),
    (lambda d: d["form"][0].update(options=["one"]), "at least two"),
    (lambda d: d["tlx"].pop(), "six NASA-TLX scales"),
    (lambda d: d["participants"][0].update(id="alice"), "pseudonymous id"),
    (lambda d: d["participants"][0].update(id="../P01"), "pseudonymous id"),
    (lambda d: d["participants"].append(dict(d["participants"][0])), "appears twice"),
    (lambda d: d["participants"][0].update(order=["dcoach"]), "order must be"),
    (lambda d: d.update(version=7), "version must be"),
]


@pytest.mark.parametrize("break_it, complaint", BROKEN)
def test_a_broken_study_file_gets_a_message_naming_the_problem(break_it, complaint):
    data = copy.deepcopy(_study().to_dict())
    break_it(data)
    with pytest.raises(StudioError, match=complaint):
        validate(data, source="study.json")


def test_participant_lookup_refuses_unknown_and_malformed_ids():
    study = _study(participants=2)
    assert study.order("P02") == ("hg_dagger", "dcoach")
    with pytest.raises(StudioError, match="not in study"):
        study.order("P09")
    with pytest.raises(StudioError, match="bad participant id"):
        study.order("../P01")


def test_the_cli_writes_shows_and_explains(tmp_path):
    def studio(*args):
        return subprocess.run([sys.executable, "-m", "studio.cli", "study", *args, "--studies", str(tmp_path)],
                              capture_output=True, text=True, timeout=60)

    made = studio("init", "pilot", "--participants", "4", "--time-limit", "120")
    assert made.returncode == 0 and "4 participants" in made.stdout
    shown = studio("show", "pilot")
    assert shown.returncode == 0 and "P04  hg_dagger -> dcoach" in shown.stdout
    (tmp_path / "pilot" / "study.json").write_text('{"name": "pilot"')
    broken = studio("show", "pilot")
    assert broken.returncode == 2 and "cannot be read" in broken.stderr and "Traceback" not in broken.stderr
    for args, complaint in ((("init", "../x"), "bad study name"), (("show", "nope"), "no study"),
                            (("init", "p2", "--participants", "0"), "--participants")):
        result = studio(*args)
        assert result.returncode == 2 and complaint in result.stderr and "Traceback" not in result.stderr
