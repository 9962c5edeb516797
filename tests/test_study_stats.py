"""The study report's statistics: against scipy's own results, against brute-force enumeration and
values worked out by hand, and end to end on an eight-participant study."""

import itertools
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats as scipy_stats
from study_fixtures import TLX, take_part

from studio.study import stats
from studio.study.config import StudyPlan, new_study, write_study
from studio.study.report import write_study_report

# eight participants, no ties and no zero differences (so scipy's "exact" distribution is the exact one)
A = np.array([62.0, 48.0, 75.0, 55.0, 40.0, 81.0, 66.0, 59.0])
B = np.array([50.0, 51.0, 60.0, 51.5, 33.0, 70.0, 58.0, 42.0])  # differences 12, -3, 15, 3.5, 7, 11, 8, 17


def _brute_force_p(d):
    """Two-sided p of the signed-rank statistic over all 2^n sign flips of the non-zero |d| (ties averaged)."""
    d = np.asarray(d, float)
    d = d[d != 0]
    ranks = scipy_stats.rankdata(np.abs(d))
    observed = ranks[d > 0].sum()
    total = ranks.sum()
    sums = [sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product((0, 1), repeat=len(d))]
    low, high = min(observed, total - observed), max(observed, total - observed)
    return min(1.0, sum(s <= low + 1e-9 or s >= high - 1e-9 for s in sums) / len(sums))


def test_wilcoxon_matches_scipy_exact_on_a_fixed_table():
    result = stats.wilcoxon_paired("x", A, B)
    reference = scipy_stats.wilcoxon(A, B, method="exact")
    assert result.statistic == reference.statistic and result.p == pytest.approx(reference.pvalue, abs=1e-12)
    d = A - B  # one negative difference, and it has the smallest rank
    assert result.statistic == 1 and result.p == pytest.approx(2 * 2 / 256)  # W <= 1: {}, {1}
    assert result.r == pytest.approx((36 - 2 * 1) / 36)  # R+ = 35, R- = 1 of 36
    assert result.n == result.n_nonzero == 8 and result.median_difference == pytest.approx(np.median(d))


def test_wilcoxon_with_ties_and_zeros_is_exact_over_every_sign_flip():
    a = np.array([60, 40, 55, 70, 35, 50, 45, 65])
    b = np.array([50, 45, 55, 60, 25, 40, 40, 50])  # differences 10, -5, 0, 10, 10, 10, 5, 15: ties and a zero
    result = stats.wilcoxon_paired("tlx", a, b)
    assert (result.n, result.n_nonzero) == (8, 7)
    assert result.p == pytest.approx(_brute_force_p(a - b), abs=1e-12)
    ranks = scipy_stats.rankdata([10, 5, 10, 10, 10, 5, 15])  # 4.5, 1.5, 4.5, 4.5, 4.5, 1.5, 7
    assert result.statistic == pytest.approx(1.5) and result.r == pytest.approx((ranks.sum() - 3.0) / ranks.sum())
    same = stats.wilcoxon_paired("same", a, a)
    assert same.p is None and same.r is None and same.n_nonzero == 0


def test_the_floors_of_eight_participants_worked_out_by_hand():
    assert stats.wilcoxon_floor(8) == 2 / 256 == pytest.approx(0.0078125)
    assert stats.wilcoxon_paired("all one way", np.arange(1, 9) + 10.0, np.full(8, 10.0)).p == pytest.approx(2 / 256)
    # W = 3: the sign patterns with a negative rank sum <= 3 are {}, {1}, {2}, {3}, {1,2}: p = 10/256; W = 4 adds {4}, {1,3}
    assert stats.wilcoxon_exact_p(3, 8) == pytest.approx(10 / 256) and stats.wilcoxon_exact_p(4, 8) == pytest.approx(14 / 256)
    assert stats.wilcoxon_critical(8) == 3 and stats.wilcoxon_critical(5) is None  # 5 pairs: 2/32 = 0.0625 at best
    assert stats.binomial_p(7, 8) == pytest.approx(18 / 256) == pytest.approx(0.0703125)  # 2 x (8 + 1) / 256
    assert stats.binomial_p(8, 8) == pytest.approx(2 / 256) and stats.binomial_needed(8) == 8
    for n in range(1, 13):
        for k in range(n + 1):
            assert stats.binomial_two_sided(k, n) == pytest.approx(scipy_stats.binomtest(k, n).pvalue, abs=1e-12)
        for w in range(n * (n + 1) // 4 + 1):
            d = -np.arange(1, n + 1, dtype=float)  # a pattern whose positive rank sum is w, if one exists
            chosen = _subset_with_sum(n, w)
            if chosen is None:
                continue
            d[[r - 1 for r in chosen]] *= -1
            assert stats.wilcoxon_exact_p(w, n) == pytest.approx(scipy_stats.wilcoxon(d, method="exact").pvalue, abs=1e-12)
    sentence = stats.limits_sentence(8)
    assert "2/2^8 = 0.0078" in sentence and "at least 8 of 8" in sentence and "7 of 8: p = 0.070" in sentence


def _subset_with_sum(n, w):
    for size in range(n + 1):
        for subset in itertools.combinations(range(1, n + 1), size):
            if sum(subset) == w:
                return subset
    return None


def test_holm():
    assert stats.holm([0.01, 0.04, 0.03, None]) == pytest.approx([0.03, 0.06, 0.06, None])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_the_report_tests_eight_participants(tmp_path):
    study = new_study("paired", StudyPlan(participants=8, time_limit_s=60, practice_s=0, episode_seconds=5))
    studies, sessions = tmp_path / "studies", tmp_path / "sessions"
    write_study(studies, study)
    for i, pid in enumerate(study.participants):
        returns = {"dcoach": [-400.0, -300.0, -100.0 - i, -100.0 - 2 * i], "hg_dagger": [-400.0, -300.0, -200.0, -150.0 - i]}
        tlx = {"dcoach": {**TLX, "frustration": 20}, "hg_dagger": {**TLX, "frustration": 70, "mental": 60 + 5 * (i % 3)}}
        take_part(
            study,
            studies,
            sessions,
            pid,
            returns=returns,
            tlx=tlx,
            preference="hg_dagger" if i == 5 else "dcoach",
            succeed={"dcoach": (4,)},
        )
    summary = write_study_report(study, studies, sessions, tmp_path / "report")
    statistics = summary["statistics"]
    rows = {r["measure"]: r for r in statistics["paired"]}
    frustration = rows["NASA-TLX frustration"]
    assert (frustration["n"], frustration["statistic"], frustration["r"]) == (8, 0.0, -1.0)
    assert frustration["p"] == pytest.approx(2 / 256)
    mental = rows["NASA-TLX mental"]  # 5 of 8 differ (all lower with dcoach), by 5 or 10: ties
    assert mental["n_nonzero"] == 5 and mental["r"] == -1.0 and mental["p"] == pytest.approx(2 / 32)
    assert rows["NASA-TLX physical"]["p"] is None  # no participant's answers differ
    final = rows["final return (last 3 episodes)"]  # the mean of episodes 2-4 of each teaching session
    dcoach = [np.mean([-300.0, -100.0 - i, -100.0 - 2 * i]) for i in range(8)]
    hg = [np.mean([-300.0, -200.0, -150.0 - i]) for i in range(8)]
    reference = scipy_stats.wilcoxon(dcoach, hg, method=scipy_stats.PermutationMethod())
    assert final["p"] == pytest.approx(reference.pvalue) and final["median_difference"] == pytest.approx(np.median(np.subtract(dcoach, hg)))
    assert rows["final success (share of the last 3 episodes)"]["median_a"] == pytest.approx(1 / 3)
    holm = stats.holm([r["p"] for r in statistics["paired"]])
    assert [r["p_holm"] for r in statistics["paired"]] == pytest.approx(holm)
    assert statistics["preference"] == {"n": 8, "dcoach": 7, "hg_dagger": 1, "p": pytest.approx(18 / 256)}
    order = {r["measure"]: r for r in statistics["order"]}["final return (last 3 episodes)"]
    first = [dcoach[i] if i % 2 == 0 else hg[i] for i in range(8)]  # P01, P03, ... start with dcoach
    second = [hg[i] if i % 2 == 0 else dcoach[i] for i in range(8)]
    assert order["p"] == pytest.approx(scipy_stats.wilcoxon(first, second, method=scipy_stats.PermutationMethod()).pvalue)
    assert statistics["n"] == 8 and "2/2^8 = 0.0078" in statistics["limits"]
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Statistics: dcoach against hg_dagger" in text and "| NASA-TLX frustration | 8 | 20 | 70 | -50 | 0 | 0.0078 |" in text
    assert "Preference: 7 of 8 chose dcoach" in text and "p = 0.0703" in text and "What 8 participants can show" in text
    assert (tmp_path / "report" / "participants.png").stat().st_size > 1000
    assert len((tmp_path / "report" / "statistics.csv").read_text().splitlines()) == 1 + 9 + 2


def test_the_report_stays_free_of_torch_and_loads_scipy_only_when_it_tests():
    code = (
        "import sys, studio.study.report, studio.study.status, studio.study.withdraw, studio.study.estimate; "
        "print('torch' in sys.modules, 'scipy' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["False", "False"], out.stderr
