"""Paired statistics for a within-subject study of two conditions, and what n participants can show.

Every participant teaches with both conditions, so each comparison is paired: the Wilcoxon
signed-rank test on the per-participant differences d = first condition - second (zero
differences dropped, Wilcoxon's convention), its p-value exact over all 2^n sign flips (scipy's
permutation method, which stays exact with the ties that NASA-TLX's steps of 5 make; up to
EXACT_MAX pairs, beyond that scipy's own choice), and the matched-pairs rank-biserial correlation
r = (R+ - R-) / (R+ + R-) as its effect size (Kerby 2014; +1: every difference favours the first
condition, i.e. the first is higher). The preference is an exact two-sided binomial test against
1/2. The order effect is the same Wilcoxon on the first session against the second, whatever the
condition. Holm's step-down adjustment is given across a family of tests.

With few participants the exact tests have hard floors, computed here rather than quoted:
``wilcoxon_floor(n)`` is the smallest two-sided p of n non-zero differences (2 / 2^n: all of one
sign) and ``wilcoxon_critical(n)`` the largest W with p < alpha; ``binomial_needed(n)`` is how
many of n must choose one condition for p < alpha (n = 8: all 8, p = 2/256; 7 of 8 gives
18/256 = 0.070).

scipy is imported inside the functions that need it, so the report's module starts without it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

EXACT_MAX = 20  # pairs up to which the Wilcoxon p enumerates every sign flip (2^20 = 1M)


@dataclasses.dataclass(frozen=True)
class Paired:
    """One paired comparison: a against b over the participants who have both."""

    measure: str
    n: int  # pairs
    n_nonzero: int  # pairs with a non-zero difference (the ones the test ranks)
    median_a: float | None
    median_b: float | None
    median_difference: float | None  # of a - b
    statistic: float | None  # W: the smaller of the two rank sums
    p: float | None  # two-sided; None: no non-zero difference
    r: float | None  # matched-pairs rank-biserial correlation
    p_holm: float | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def rank_biserial(d) -> float | None:
    """(R+ - R-) / (R+ + R-) over the non-zero differences, average ranks for ties (None: none)."""
    from scipy.stats import rankdata

    d = np.asarray(d, float)
    d = d[d != 0]
    if not len(d):
        return None
    ranks = rankdata(np.abs(d))
    plus, minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return float((plus - minus) / (plus + minus))


def wilcoxon_paired(measure: str, a, b) -> Paired:
    """The Wilcoxon signed-rank test of a against b (same length, pair i = participant i)."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"{measure}: {len(a)} values against {len(b)}: the pairs must match")
    d = a - b
    nonzero = d[d != 0]
    medians = [float(np.median(x)) if len(x) else None for x in (a, b, d)]
    if not len(nonzero):
        return Paired(measure, len(d), 0, *medians, None, None, None)
    if len(nonzero) == 1:  # (scipy's permutation test wants two) one sign flip of one rank: W = 0, p = 1
        return Paired(measure, len(d), 1, *medians, 0.0, 1.0, rank_biserial(nonzero))
    method = stats.PermutationMethod(n_resamples=2 ** len(nonzero)) if len(nonzero) <= EXACT_MAX else "auto"
    result = stats.wilcoxon(nonzero, zero_method="wilcox", alternative="two-sided", method=method)
    return Paired(measure, len(d), len(nonzero), *medians, float(result.statistic), float(min(1.0, result.pvalue)), rank_biserial(nonzero))


def binomial_p(k: int, n: int) -> float | None:
    """Two-sided exact binomial p of k successes in n against 1/2 (None when n = 0)."""
    from scipy.stats import binomtest

    return float(binomtest(k, n, 0.5).pvalue) if n else None


def holm(ps: list[float | None]) -> list[float | None]:
    """Holm's step-down adjusted p-values (None stays None and does not count)."""
    indexed = sorted((p, i) for i, p in enumerate(ps) if p is not None)
    adjusted: list[float | None] = [None] * len(ps)
    running = 0.0
    for rank, (p, i) in enumerate(indexed):
        running = max(running, min(1.0, (len(indexed) - rank) * p))
        adjusted[i] = running
    return adjusted


def with_holm(results: list[Paired]) -> list[Paired]:
    adjusted = holm([r.p for r in results])
    return [dataclasses.replace(r, p_holm=q) for r, q in zip(results, adjusted)]


def _signed_rank_counts(n: int) -> list[int]:
    """counts[w] = how many of the 2^n sign patterns of ranks 1..n have a positive rank sum w."""
    counts = [1] + [0] * (n * (n + 1) // 2)
    for rank in range(1, n + 1):
        for w in range(len(counts) - 1, rank - 1, -1):
            counts[w] += counts[w - rank]
    return counts


def wilcoxon_exact_p(w: int, n: int) -> float:
    """Two-sided exact p of W = w (the smaller rank sum) with n non-zero, untied differences."""
    counts = _signed_rank_counts(n)
    return min(1.0, 2 * sum(counts[: w + 1]) / 2**n)


def wilcoxon_floor(n: int) -> float:
    """The smallest two-sided exact Wilcoxon p that n pairs can give (every difference of one sign)."""
    return wilcoxon_exact_p(0, n)


def wilcoxon_critical(n: int, alpha: float = 0.05) -> int | None:
    """The largest W whose two-sided exact p is below alpha (None: not even W = 0 is)."""
    best = None
    for w in range(n * (n + 1) // 4 + 1):
        if wilcoxon_exact_p(w, n) < alpha:
            best = w
    return best


def binomial_two_sided(k: int, n: int) -> float:
    """Two-sided exact binomial p against 1/2, by hand: the tails as extreme as k of n."""
    extreme = max(k, n - k)
    tail = sum(math.comb(n, j) for j in range(extreme, n + 1)) / 2**n
    return min(1.0, 2 * tail) if 2 * extreme != n else 1.0


def binomial_needed(n: int, alpha: float = 0.05) -> int | None:
    """How many of n must choose the same condition for a two-sided p below alpha (None: impossible)."""
    for k in range((n + 1) // 2, n + 1):
        if binomial_two_sided(k, n) < alpha:
            return k
    return None


def limits_sentence(n: int, alpha: float = 0.05) -> str:
    """What a study of n paired participants can and cannot show, in numbers."""
    if n < 1:
        return "No participant has both conditions yet: nothing can be tested."
    floor, critical, needed = wilcoxon_floor(n), wilcoxon_critical(n, alpha), binomial_needed(n, alpha)
    wilcoxon = (
        f"the smallest two-sided exact Wilcoxon p is 2/2^{n} = {floor:.4f} (all {n} differences of one sign; "
        "a zero difference drops out and raises it)"
        + (f", and p < {alpha:g} needs W <= {critical}" if critical is not None else f", so no result can reach p < {alpha:g}")
    )
    if needed is None:
        binomial = f"no split of {n} preferences reaches p < {alpha:g}"
    else:
        binomial = (
            f"the preference reaches p < {alpha:g} only when at least {needed} of {n} choose the same condition "
            f"({needed} of {n}: p = {binomial_two_sided(needed, n):.4f}"
            + (f"; {needed - 1} of {n}: p = {binomial_two_sided(needed - 1, n):.3f})" if needed - 1 > n / 2 else ")")
        )
    if critical is None:
        verdict = (
            f"So {n} participants cannot give a significant result on any measure: report the effect sizes and each participant's values."
        )
    else:
        verdict = (
            f"So only large effects shown by nearly every participant can come out significant, and with several "
            f"measures some p < {alpha:g} turns up by chance (see the Holm column); a p above it is not evidence that "
            "the conditions are alike. Read the effect sizes and each participant's values, not the p-values alone."
        )
    return f"With n = {n}: {wilcoxon}; {binomial}. {verdict}"
