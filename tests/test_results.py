"""RESULTS.md and docs/results.md are what benchmarks/results.py writes from the recorded summaries.

A new or changed summary under benchmarks/results/ (a finished run of a sweep among them) makes
this fail until `python benchmarks/results.py` is run again and the two pages are committed.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = ("RESULTS.md", "docs/results.md")


def _generate(out: Path) -> None:
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "results.py"), "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert result.returncode == 0, result.stderr


def test_the_results_pages_are_current(tmp_path):
    _generate(tmp_path)
    for name in PAGES:
        assert (tmp_path / name).read_bytes() == (ROOT / name).read_bytes(), (
            f"{name} is out of date: run `python benchmarks/results.py` and commit {', '.join(PAGES)}"
        )


def test_two_runs_write_the_same_bytes(tmp_path):
    _generate(tmp_path / "a")
    _generate(tmp_path / "b")
    for name in PAGES:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_the_site_page_links_nothing_outside_docs(tmp_path):
    _generate(tmp_path)
    text = (tmp_path / "docs" / "results.md").read_text()
    targets = [part.split(")", 1)[0] for part in text.split("](")[1:]]
    assert targets, "the site page links its history pages"
    assert all(t.startswith("#") or t.startswith("history/") for t in targets), targets
