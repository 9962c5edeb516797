"""A study in the browser: one participant through consent, form, instructions, practice and teaching
with the keys, NASA-TLX (every slider starts unset; Continue waits until each has been moved), the
second condition and the preference; then a scripted pilot run in lockstep over the API, and the
reports: the participant's (the pilot left out) and the pilot's, with the orders, the questionnaire
rows and the plots."""

import csv
import json
import subprocess
import sys

from helpers import free_port, wait_until

from studio.core.config import serve_config
from studio.runs.serve import StudioServer
from studio.sessions.catalog import read_events, read_metadata, session_folder
from studio.study.config import StudyPlan, new_study, write_study


def test_a_participant_goes_through_the_study_in_the_browser(tmp_path, browser_context):
    study = new_study("pilot", StudyPlan(participants=2, time_limit_s=3, practice_s=1, episode_seconds=1))
    write_study(tmp_path / "studies", study)
    config = serve_config(sessions_dir=str(tmp_path / "sessions"))
    server = StudioServer(
        config, port=free_port(), api_port=free_port(), study={"study": study, "participant": "P01", "studies": tmp_path / "studies"}
    ).start()
    page = browser_context.new_page()
    try:
        page.goto(server.url)
        page.wait_for_selector("text=Before we start", timeout=30_000)
        page.get_by_role("button", name="I agree").click()
        page.wait_for_selector("text=About you")
        page.get_by_role("button", name="Continue").click()  # nothing chosen: the page says what is missing
        page.wait_for_selector("text=Age range: choose one of")
        for name, value in (
            ("age_range", "25-34"),
            ("handedness", "right"),
            ("video_games", "some"),
            ("robots", "none"),
            ("machine_learning", "a little"),
        ):
            page.select_option(f"select[name={name}]", value)
        page.get_by_role("button", name="Continue").click()
        for position, method, slider_value in ((1, "D-COACH", 35), (2, "HG-DAgger", 70)):
            page.wait_for_selector(f"text=Way of teaching {position} of 2")
            assert method in page.locator("#studio-study h2").inner_text()
            page.get_by_role("button", name="Start practice").click()
            page.wait_for_selector("#studio-countdown >> text=Practice", timeout=10_000)
            page.wait_for_selector(f"#studio-countdown >> text=Teaching {position} of 2", timeout=20_000)
            assert page.get_by_role("button", name="Evaluate").count() == 0  # the protocol decides, not the participant
            page.wait_for_function("window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0", timeout=10_000)
            page.keyboard.down("ArrowRight")  # the keys teach during the timed session
            page.wait_for_timeout(600)
            page.keyboard.up("ArrowRight")
            page.wait_for_selector("text=How was teaching by", timeout=20_000)
            sliders = page.locator("#studio-study input[type=range]")
            assert sliders.count() == 6
            assert page.locator("#studio-study input[type=range].unset").count() == 6  # no thumb: no answer yet
            assert page.locator("#studio-study output").all_inner_texts() == ["\u2013"] * 6
            assert page.get_by_role("button", name="Continue").is_disabled()
            sliders.nth(0).click()  # a real click on the bare track counts as moving it (as jsPsych's require_movement)
            assert page.locator("#studio-study input[type=range].unset").count() == 5
            for i in range(6):
                if i < 5:  # Continue waits until every slider has been moved
                    assert page.get_by_role("button", name="Continue").is_disabled()
                    assert f"{5 - i} of 6 still to move" in page.locator("#studio-tlx-left").inner_text()
                sliders.nth((i + 1) % 6).evaluate(f"(s) => {{ s.value = {slider_value}; s.dispatchEvent(new Event('input')); }}")
            assert page.locator("#studio-study input[type=range].unset").count() == 0
            assert page.locator("#studio-study output").all_inner_texts() == [str(slider_value)] * 6
            page.get_by_role("button", name="Continue").click()
        page.wait_for_selector("text=Which way of teaching did you prefer?")
        page.get_by_label("The first: correcting (D-COACH)").check()
        page.fill("textarea[name=reason]", "it was easier to say which way")
        page.get_by_role("button", name="Finish").click()
        page.wait_for_selector("text=Thank you!", timeout=10_000)
        runner = server.ui.study_runner
        assert wait_until(lambda: runner.protocol.done, 10)
    finally:
        page.close()
        server.stop()
    progress = json.loads((tmp_path / "studies" / "pilot" / "participants" / "P01.json").read_text())
    assert progress["form"]["age_range"] == "25-34" and progress["preference"] == {
        "choice": "dcoach",
        "reason": "it was easier to say which way",
    }
    assert [c["tlx"]["mental"] for c in progress["conditions"]] == [35, 70]
    assert [c["tlx_moved"] for c in progress["conditions"]] == [[s["id"] for s in study.tlx]] * 2
    for condition in progress["conditions"]:
        folder = session_folder(tmp_path / "sessions", condition["sessions"]["teach"])
        metadata = read_metadata(folder)
        assert metadata["participant"] == "P01" and metadata["condition"] == condition["method"] and metadata["status"] == "complete"
        applied = [e for e in read_events(folder) if e["type"] == "applied" and e["source"] == "keyboard"]
        assert len(applied) >= 5  # the held key reached the learner in this condition's session

    # a scripted pilot run (lockstep, answers over the API) of P02; then the participants' report and the pilot's
    from test_study_run import _run_participant

    assert _run_participant(tmp_path, "P02")[-1] == "done"

    def report(*args):
        out = tmp_path / ("pilot-report" if args else "report")
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "studio.cli",
                "report",
                "--study",
                "pilot",
                "--studies",
                str(tmp_path / "studies"),
                "--sessions",
                str(tmp_path / "sessions"),
                "--out",
                str(out),
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 0, result.stderr
        return result.stdout, list(csv.DictReader(open(out / "answers.csv"))), list(csv.DictReader(open(out / "episodes.csv"))), out

    text, answers, episodes, out = report()
    assert "| P01 | dcoach -> hg_dagger | done |" in text and "| P02 |" not in text
    assert "1 pilot run(s) in studies/pilot/pilot are not in this report" in text
    assert "NASA-TLX: 2 of 2 answers record that every slider was moved" in text
    assert {(a["participant"], a["condition"]) for a in answers if a["item"] == "mental"} == {("P01", "dcoach"), ("P01", "hg_dagger")}
    assert {r["participant"] for r in episodes} == {"P01"} and {r["condition"] for r in episodes} == {"dcoach", "hg_dagger"}
    for name in ("curves.png", "participants.png", "success.png", "tlx.png"):
        assert (out / name).stat().st_size > 1000
    text, answers, episodes, _ = report("--pilot")
    assert text.startswith("# Study pilot: PILOT runs") and "| P02 | hg_dagger -> dcoach | done |" in text and "| P01 |" not in text
    assert sorted(a["value"] for a in answers if a["item"] == "choice") == ["dcoach"]
    assert {r["participant"] for r in episodes} == {"P02"}
