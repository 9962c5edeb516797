"""The study file: counterbalanced orders, pseudonymous ids, and clear errors for a broken file."""

import copy
import dataclasses
import json
import subprocess
import sys
from collections import Counter
from itertools import permutations

import pytest

from studio.core.errors import StudioError
from studio.study.config import StudyPlan, counterbalanced_orders, load_study, new_study, validate, write_study


def _study(**values):
    return new_study("pilot", StudyPlan(**values))  # the defaults: 8 participants, dcoach and hg_dagger, the paper's times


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
    assert set(data) == {
        "name",
        "version",
        "env",
        "conditions",
        "time_limit_s",
        "practice_s",
        "episode_seconds",
        "settings",
        "consent",
        "form",
        "tlx",
        "participants",
    }
    assert data["version"] == 2 and data["settings"] == {
        "arch": "full",
        "precision": "auto",
        "hz": 20.0,
        "wm_updates_per_step": None,
        "feature_refresh": 100,
        "policy_share": 0.6,
        "wm_floor": 0.3,
        "credit_steps": 1,
        "reaction_steps": 0,
        "press_reaction": 0.35,
        "rest_after": 600,
    }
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
        return subprocess.run(
            [sys.executable, "-m", "studio.cli", "study", *args, "--studies", str(tmp_path)], capture_output=True, text=True, timeout=60
        )

    made = studio("init", "pilot", "--participants", "4", "--time-limit", "120")
    assert made.returncode == 0 and "4 participants" in made.stdout
    shown = studio("show", "pilot")
    assert shown.returncode == 0 and "P04  hg_dagger -> dcoach" in shown.stdout
    (tmp_path / "pilot" / "study.json").write_text('{"name": "pilot"')
    broken = studio("show", "pilot")
    assert broken.returncode == 2 and "cannot be read" in broken.stderr and "Traceback" not in broken.stderr
    for args, complaint in (
        (("init", "../x"), "bad study name"),
        (("show", "nope"), "no study"),
        (("init", "p2", "--participants", "0"), "--participants"),
    ):
        result = studio(*args)
        assert result.returncode == 2 and complaint in result.stderr and "Traceback" not in result.stderr


def test_study_init_flags_are_the_study_plans_fields(tmp_path):
    import contextlib
    import io

    from studio.cli import build_parser, main
    from studio.core import flags

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        build_parser().parse_args(["study", "init", "--help"])
    text = " ".join(out.getvalue().split())
    docs = flags.field_docs(StudyPlan)
    assert set(docs) == {f.name for f in dataclasses.fields(StudyPlan)}  # every field has its docstring
    assert f"--time-limit TIME_LIMIT {docs['time_limit_s']} (default: 500)" in text
    assert f"--practice PRACTICE {docs['practice_s']} (default: 60)" in text
    assert f"--conditions CONDITIONS {docs['conditions']} (default: dcoach,hg_dagger)" in text
    assert f"--seed-per-participant {docs['seed_per_participant']}" in text
    for default in ("(default: 8)", "(default: 500)", "(default: 20)", "(default: full)"):
        assert text.count(default) == (2 if default == "(default: 20)" else 1), default  # --episode-seconds and --hz: 20
    assert "(default: None)" not in text and "(default: False)" not in text

    assert (
        main(
            [
                "study",
                "init",
                "mine",
                "--studies",
                str(tmp_path),
                "--participants",
                "3",
                "--conditions",
                "hg_dagger, dcoach",
                "--env",
                "mountaincar",
                "--time-limit",
                "90",
                "--practice",
                "0",
                "--episode-seconds",
                "5",
                "--arch",
                "mless",
                "--hz",
                "10",
                "--seed",
                "4",
                "--seed-per-participant",
            ]
        )
        == 0
    )
    study = load_study(tmp_path, "mine")
    assert study == new_study(
        "mine",
        StudyPlan(
            participants=3,
            conditions="hg_dagger,dcoach",
            env="mountaincar",
            time_limit_s=90,
            practice_s=0,
            episode_seconds=5,
            arch="mless",
            hz=10,
            seed=4,
            seed_per_participant=True,
        ),
    )
    assert (list(study.participants), study.conditions, study.env) == (["P01", "P02", "P03"], ("hg_dagger", "dcoach"), "mountaincar")
    assert (study.time_limit_s, study.practice_s, study.episode_steps) == (90.0, 0.0, 50)
    assert (study.settings.arch, study.settings.hz, [study.seed(p) for p in study.participants]) == ("mless", 10.0, [4, 5, 6])
    assert main(["study", "init", "plain", "--studies", str(tmp_path)]) == 0
    assert load_study(tmp_path, "plain") == new_study("plain", StudyPlan())  # no flags: the plan's defaults


def test_a_study_pins_the_credit_window_and_the_reaction_shift(tmp_path):
    """`study init --credit-steps 7 --reaction-steps 6` pins them for every session; an older file without
    them runs with the paper's pairing."""
    import json

    from studio.cli import main
    from studio.core.config import serve_config
    from studio.study.config import load_study, study_path

    assert (
        main(
            ["study", "init", "late", "--studies", str(tmp_path), "--participants", "2", "--credit-steps", "7", "--reaction-steps", "6"]
            + ["--press-reaction", "0.3"]
        )
        == 0
    )
    study = load_study(tmp_path, "late")
    config = study.session_config(serve_config(), "P01", "bdcoach" if "bdcoach" in study.conditions else study.conditions[0])
    assert config.dcoach.credit_steps == 7 and config.dcoach.reaction_steps == 6 and config.press_reaction == 0.3
    assert config.world_model.rest_after == 600  # serve's default, pinned
    path = study_path(tmp_path, "late")
    data = json.loads(path.read_text())
    for name in ("credit_steps", "reaction_steps", "press_reaction", "rest_after"):
        del data["settings"][name]
    path.write_text(json.dumps(data))
    older = load_study(tmp_path, "late").session_config(serve_config(), "P01", "dcoach")
    assert older.dcoach.credit_steps == 1 and older.dcoach.reaction_steps == 0 and older.press_reaction == 0.0
    assert older.world_model.rest_after == 0  # a file from before the rest never rests
