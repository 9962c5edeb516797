"""What the paper reports (docs/method.md), for reports to print beside studio's own figures.

Only Table I is a table of numbers: the occluded Car Racing task's final return normalised to
DAgger-Full. Fig. 4 (pendulum) and Supplement Fig. 3 (mountain car) are learning curves whose
findings are stated in words, for the Full architecture only. Torch-free on purpose: `studio
report` reads it.
"""

from __future__ import annotations

# Table I: occluded Car Racing, final return normalised to DAgger-Full.
TABLE_I = {
    "dcoach": {"full": 0.97, "mless": 0.76, "dpl": 0.68},
    "dagger": {"full": 1.00, "mless": 0.87, "dpl": 0.96},
    "hg_dagger": {"full": 0.89, "mless": 0.69, "dpl": 0.90},
}
TABLE_I_ENV = "carracing"
TABLE_I_REFERENCE = ("dagger", "full")  # the configuration Table I scores 1.00

# Fig. 4 (pendulum, 7000 steps) and Supplement Fig. 3 (mountain car, about 1750 steps), Full only.
FINDINGS = {
    "pendulum": {
        "dcoach": "Fig. 4: slower than DAgger and HG-DAgger while swinging up, overtakes them during balancing and ends highest, near the oracle",
        "hg_dagger": "Fig. 4: rises faster than D-COACH while swinging up; D-COACH ends above it",
        "dagger": "Fig. 4: rises faster than D-COACH while swinging up; D-COACH ends above it",
    },
    "mountaincar": {
        "dagger": "Supp. Fig. 3: the fastest of the three; reaches the oracle's return",
        "hg_dagger": "Supp. Fig. 3: second, after DAgger; reaches the oracle's return",
        "dcoach": "Supp. Fig. 3: the slowest of the three; reaches the oracle's return",
    },
}


def table_i(env: str, method: str, arch: str) -> float | None:
    """Table I's number for this configuration, or None where the paper has none."""
    return TABLE_I.get(method, {}).get(arch) if env == TABLE_I_ENV else None


def finding(env: str, method: str, arch: str) -> str | None:
    """The paper's finding in words for this configuration, or None."""
    return FINDINGS.get(env, {}).get(method) if arch == "full" else None


def anchor(env: str, method: str, arch: str) -> str:
    """One line: the paper's number or finding for this configuration."""
    number = table_i(env, method, arch)
    if number is not None:
        return f"Table I: {number:.2f} (vs DAgger-Full)"
    return finding(env, method, arch) or "no anchor in the paper"
