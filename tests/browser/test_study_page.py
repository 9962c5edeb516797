"""A study of two participants: one in the browser (consent, form, instructions, practice and teaching
with the keys, NASA-TLX, the second condition, the preference), one scripted in lockstep over the API;
then the report, with the counterbalanced orders, the questionnaire rows and the plots."""

import csv
import json
import subprocess
import sys

from helpers import free_port, wait_until

from studio.config import serve_config
from studio.serve import StudioServer
from studio.sessions.catalog import read_events, read_metadata, session_folder
from studio.study.config import new_study, write_study


def test_a_participant_goes_through_the_study_in_the_browser(tmp_path, browser_context):
    study = new_study("pilot", participants=2, conditions=("dcoach", "hg_dagger"), env="pendulum", time_limit_s=3,
                      practice_s=1, episode_seconds=1)
    write_study(tmp_path / "studies", study)
    config = serve_config(sessions_dir=str(tmp_path / "sessions"))
    server = StudioServer(config, port=free_port(), api_port=free_port(),
                          study={"study": study, "participant": "P01", "studies": tmp_path / "studies"}).start()
    page = browser_context.new_page()
    try:
        page.goto(server.url)
        page.wait_for_selector("text=Before we start", timeout=30_000)
        page.get_by_role("button", name="I agree").click()
        page.wait_for_selector("text=About you")
        page.get_by_role("button", name="Continue").click()  # nothing chosen: the page says what is missing
        page.wait_for_selector("text=Age range: choose one of")
        for name, value in (("age_range", "25-34"), ("handedness", "right"), ("video_games", "some"),
                            ("robots", "none"), ("machine_learning", "a little")):
            page.select_option(f"select[name={name}]", value)
        page.get_by_role("button", name="Continue").click()
        for position, method, slider_value in ((1, "D-COACH", 35), (2, "HG-DAgger", 70)):
            page.wait_for_selector(f"text=Way of teaching {position} of 2")
            assert method in page.locator("#studio-study h2").inner_text()
            page.get_by_role("button", name="Start practice").click()
            page.wait_for_selector("#studio-countdown >> text=Practice", timeout=10_000)
            page.wait_for_selector(f"#studio-countdown >> text=Teaching {position} of 2", timeout=20_000)
            assert page.get_by_role("button", name="Evaluate").count() == 0  # the protocol decides, not the participant
            page.wait_for_function("window.__studio.connected && Object.keys(window.__studio.controls.keys).length > 0",
                                   timeout=10_000)
            page.keyboard.down("ArrowRight")  # the keys teach during the timed session
            page.wait_for_timeout(600)
            page.keyboard.up("ArrowRight")
            page.wait_for_selector("text=How was teaching by", timeout=20_000)
            page.evaluate(f"""() => document.querySelectorAll('#studio-study input[type=range]').forEach((s) => {{
                s.value = {slider_value}; s.dispatchEvent(new Event('input')); }})""")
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
    assert progress["form"]["age_range"] == "25-34" and progress["preference"] == {"choice": "dcoach", "reason": "it was easier to say which way"}
    assert [c["tlx"]["mental"] for c in progress["conditions"]] == [35, 70]
    for condition in progress["conditions"]:
        folder = session_folder(tmp_path / "sessions", condition["sessions"]["teach"])
        metadata = read_metadata(folder)
        assert metadata["participant"] == "P01" and metadata["condition"] == condition["method"] and metadata["status"] == "complete"
        applied = [e for e in read_events(folder) if e["type"] == "applied" and e["source"] == "keyboard"]
        assert len(applied) >= 5  # the held key reached the learner in this condition's session

    # the second participant is scripted (lockstep, answers over the API); then the study's report
    from test_study_run import _run_participant

    assert _run_participant(tmp_path, "P02")[-1] == "done"
    report = subprocess.run([sys.executable, "-m", "studio.cli", "report", "--study", "pilot", "--studies", str(tmp_path / "studies"),
                             "--sessions", str(tmp_path / "sessions"), "--out", str(tmp_path / "report")],
                            capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    assert "| P01 | dcoach -> hg_dagger | done |" in report.stdout and "| P02 | hg_dagger -> dcoach | done |" in report.stdout
    answers = list(csv.DictReader(open(tmp_path / "report" / "answers.csv")))
    assert {(a["participant"], a["condition"]) for a in answers if a["item"] == "mental"} == {
        ("P01", "dcoach"), ("P01", "hg_dagger"), ("P02", "dcoach"), ("P02", "hg_dagger")}
    assert sorted(a["value"] for a in answers if a["item"] == "choice") == ["dcoach", "dcoach"]
    episodes = list(csv.DictReader(open(tmp_path / "report" / "episodes.csv")))
    assert {r["participant"] for r in episodes} == {"P01", "P02"} and {r["condition"] for r in episodes} == {"dcoach", "hg_dagger"}
    for name in ("curves.png", "success.png", "tlx.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000
