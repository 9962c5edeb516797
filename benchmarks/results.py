"""RESULTS.md and docs/results.md: the results that hold today, read from the recorded summaries.

    python benchmarks/results.py [--out DIR] [--check]

Every figure on the two pages is computed here from files under benchmarks/results/ (each run's
summary.json and curves.csv, a sweep's sweep.json, the learner cost tables' JSON); none is typed
in by hand. What the pages claim is the declarative table ``CLAIMS`` below: one entry per claim,
naming the table it belongs to, the paper's figure, the glob of the summaries and how to read the
figure from them. Adding a claim is adding one entry; a claim whose files are not there yet shows
as "no recorded summary yet" with the command that would record one.

How an entry's ``read`` turns its summaries into one figure (per seed unless said otherwise, then
the mean and [min, max] over the seeds of every matching summary pooled):

    final           the normalised return at the last evaluation, (R - R_random) / (R_oracle - R_random)
    at:STEP         the normalised return at evaluation STEP
    mean:A-B        the mean normalised return over the evaluations at steps A..B
    reach:X         the first evaluation step whose normalised return is >= X
    wm_copy         the world model's next-frame error over copying the frame, at the last evaluation
    table_i:GLOB    as ``final``, and the mean final return against the runs of GLOB (DAgger-Full), as
                    the paper's Table I: (R - R_random) / (R_ref - R_random)
    rate:NAME@S     a success rate at evaluation S (``rate:NAME@A-B``: its mean over A..B); the
                    summaries hold it as the mean over seeds only, so no [min, max]
    field:PATH      a number each file holds (dotted path into the JSON), one sample per file

The same tables go to RESULTS.md (paths as links) and docs/results.md (paths as code: the docs
site builds with --strict, which rejects links outside docs/). Nothing on the pages changes
between two runs over the same files: tests/test_results.py regenerates both into a temporary
folder and compares them byte for byte with the committed ones. --check does the same and exits
1 when a page is stale.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tracked_files() -> set[str] | None:
    """The files git tracks (None outside a git checkout): what the pages are made from, so that a
    sweep writing into benchmarks/results/ right now changes nothing until its runs are committed."""
    import subprocess

    try:
        listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return set(listed.decode().split("\0")) - {""}


TRACKED = _tracked_files()


def _present(path: Path) -> bool:
    """A file the pages may read: it exists and (in a git checkout) is committed or staged."""
    return path.is_file() and (TRACKED is None or path.relative_to(ROOT).as_posix() in TRACKED)


def _folder_present(path: Path) -> bool:
    if TRACKED is None:
        return path.exists()
    prefix = path.relative_to(ROOT).as_posix().rstrip("/") + "/"
    return any(name.startswith(prefix) for name in TRACKED)


RESULTS = "benchmarks/results"
PAGES = ("RESULTS.md", "docs/results.md")


@dataclass(frozen=True)
class Table:
    """One claim's table: its heading (whose slug is ``anchor``, for links to RESULTS.md#anchor)."""

    anchor: str
    title: str
    paper: str  # what the paper shows, in a line
    about: str  # what the rows measure and how they were made
    history: str  # its page in docs/history/ ("" where there is none yet)
    plots: tuple[str, ...] = ()  # commands that draw its plots again
    sweep: str = ""  # a sweep folder whose finished and planned runs the table counts


@dataclass(frozen=True)
class Claim:
    """One row: the claim, the paper's figure, where the summaries are and how to read them.

    ``files`` are globs relative to the repository root. ``where`` keeps the summaries (and a
    sweep's planned runs) whose config has these values (dotted config paths, e.g.
    ``teacher.error_prob``). ``date``, ``machine`` and ``commit`` are what the lab notebook
    recorded, shown where the files themselves record none.
    """

    table: str
    claim: str
    paper: str
    files: tuple[str, ...]
    read: str = "final"
    command: str = ""
    where: tuple[tuple[str, object], ...] = ()
    date: str = ""
    machine: str = ""
    commit: str = ""


R = RESULTS
AMD = "2-core AMD EPYC"
X86 = "2-core x86_64"
CMP3 = "python benchmarks/compare.py --env pendulum --methods dcoach hg_dagger dagger --seeds 3 --workers 2"
CMP10 = "python benchmarks/compare.py --env pendulum --methods dcoach hg_dagger --seeds 10 --workers 2 --record"
CAR6000 = "studio simulate --env carracing --method {m} --arch {a} --steps 6000 --seeds 3 --workers 1 --eval-episodes 5 --eval-every 1000"
CAR2013 = (
    "python benchmarks/compare.py --env carracing --methods {m} --archs dpl --seeds 3 --workers 1 --steps 6000 "
    "--eval-every 2000 -- --eval-episodes 2"
)
CAR20000 = (
    "studio simulate --env carracing --method dcoach --arch {a} --steps 20000 --seeds 1 --first-seed S --workers 1 "
    "--eval-episodes 5 --eval-every 2000"
)
TABLE1 = "nice -n 19 studio sweep benchmarks/table1.toml --out benchmarks/results/table1 --workers 2"
CONVEYOR = "studio simulate --env conveyor --method {m} --stages orange:6000,pear:3000 --steps 9000 --eval-episodes 5 --eval-every 500"
FIRST_STAGE = "studio simulate --env conveyor --method dcoach --stages orange:6000 --steps 6000 --seeds 2 --workers 2 --eval-episodes 5 --eval-every 500"
ROBUST = "python benchmarks/robustness.py --tasks pendulum --models step --probs 0,0.2 --seeds 3 --workers 2 --out benchmarks/results/robustness_pendulum"
BDCOACH = "studio sweep benchmarks/results/bdcoach_pendulum/spec.toml --out benchmarks/results/bdcoach_pendulum --workers 2"
LATE = "studio sweep benchmarks/results/late_pendulum/spec.toml --out benchmarks/results/late_pendulum --workers 2"
PENDULUM2 = "studio simulate --env pendulum --method dcoach --steps 7000 --seeds 2 --workers 2 --eval-every 500"
LEARNING = "python benchmarks/learning.py --case pendulum mountaincar pendulum_hg_dagger --seeds 5 --workers 2"
WARM = "python benchmarks/diagnostics/warm_start.py --workers 2 --record --out benchmarks/results/warm_start"
STUDY = "studio study init NAME, studio study run NAME for each participant, then studio report --study NAME --out OUT"
NAMES = {
    "dcoach": "D-COACH",
    "hg_dagger": "HG-DAgger",
    "dagger": "DAgger",
    "bdcoach": "BD-COACH",
    "full": "Full",
    "mless": "M-less",
    "dpl": "DPL",
}
FULL_MLESS = {"dcoach": "", "hg_dagger": "hg_", "dagger": "dagger_"}  # carracing_full_mless/<prefix><arch>
PAPER_TABLE_I = {
    ("dcoach", "full"): 0.97,
    ("dcoach", "mless"): 0.76,
    ("dcoach", "dpl"): 0.68,
    ("hg_dagger", "full"): 0.89,
    ("hg_dagger", "mless"): 0.69,
    ("hg_dagger", "dpl"): 0.90,
    ("dagger", "full"): 1.00,
    ("dagger", "mless"): 0.87,
    ("dagger", "dpl"): 0.96,
}


def _table_i(table: str, folder, reference: str, methods_archs, provenance) -> list[Claim]:
    """Table I's rows for one set of car-racing runs: ``folder(method, arch)`` is a row's glob,
    ``provenance(method, arch)`` its command, date, machine and commit."""
    return [
        Claim(
            table,
            f"{NAMES[m]}-{NAMES[a]}",
            f"{PAPER_TABLE_I[m, a]:.2f} x DAgger-Full",
            (folder(m, a),),
            f"table_i:{reference}",
            **provenance(m, a),
        )
        for m, a in methods_archs
    ]


TABLES = (
    Table(
        "pendulum-fig-4",
        "Pendulum, Fig. 4",
        "Fig. 4 (20 repetitions, 7000 steps): DAgger and HG-DAgger rise faster while the pendulum swings up; D-COACH "
        "overtakes them while it balances and ends highest, near the oracle.",
        "D-COACH, HG-DAgger and DAgger with the simulated teacher at today's defaults (`studio sweep` through "
        "benchmarks/compare.py), then the 10-seed comparison of D-COACH and HG-DAgger at the code of 2026-12-15.",
        "pendulum-and-mountain-car.md",
        (
            "studio report benchmarks/results/compare_pendulum_sweep  # report/curves_pendulum.png",
            "studio report benchmarks/results/compare_pendulum_3methods/runs/*/ --out /tmp/studio-plots/pendulum-fig-4",
        ),
    ),
    Table(
        "mountain-car-supplement-fig-3",
        "Mountain car, Supplement Fig. 3",
        "Supplement Fig. 3 (about 1750 steps): DAgger learns fastest, then HG-DAgger, then D-COACH; all three reach the oracle's return.",
        "Five seeds each, 2000 steps, recorded on 2026-12-13 at the world-model budget of that day (0.15 iterations "
        "per step, below today's calibrated one).",
        "pendulum-and-mountain-car.md",
        (
            "studio report benchmarks/results/compare_mountaincar/dcoach_full benchmarks/results/compare_mountaincar/hg_dagger_full "
            "benchmarks/results/compare_mountaincar/dagger_full --out benchmarks/results/compare_mountaincar",
        ),
    ),
    Table(
        "table-i-occluded-car-racing",
        "Table I, occluded car racing",
        "Table I (10 repetitions x 5 evaluations): final return normalised to DAgger-Full; Full ahead of M-less SRL "
        "and DPL for every method.",
        "The long sweep of benchmarks/table1.toml: 20000 steps a run, five tracks at every evaluation, 3 methods x "
        "Full and M-less x 5 seeds. It is still being filled; each row counts the seeds finished of those planned. "
        "A run takes 20-45 minutes of a free core here (the D-COACH ones 70-107 beside other work), so the 30 runs "
        "are 15-20 core-hours: on a Ray cluster of N two-core machines (`studio sweep ... --backend ray`) about "
        "30 / 2N rounds of up to 45 minutes, some 2.5 hours on 5 machines.",
        "car-racing.md",
        ("studio report benchmarks/results/table1  # report/curves_carracing.png",),
        sweep=f"{R}/table1",
    ),
    Table(
        "table-i-at-6000-steps",
        "Table I at 6000 steps",
        "Table I, as in the table above.",
        "Full and M-less at today's code (the motion target; 3 seeds, five tracks every 1000 steps), and DPL from "
        "the first comparison of 2026-12-13 (3 seeds, two tracks every 2000 steps), each against its own "
        "DAgger-Full. At 6000 steps DAgger-Full is near the random policy, which makes the ratio say little.",
        "car-racing.md",
        (
            "studio report benchmarks/results/carracing_full_mless/*/ --normalize-to benchmarks/results/carracing_full_mless/dagger_full "
            "--out /tmp/studio-plots/table-i-at-6000-steps",
            "studio report benchmarks/results/compare_carracing/*/ --normalize-to benchmarks/results/compare_carracing/dagger_full "
            "--out benchmarks/results/compare_carracing",
        ),
    ),
    Table(
        "car-racing-where-memory-pays",
        "Car racing, where memory pays",
        "Table I has the Full network (an LSTM world model) ahead of the memoryless M-less SRL on occluded car racing.",
        "D-COACH only. The 20000-step pair (2 seeds, five tracks) is read as the mean over its last five evaluations; "
        "the 6000- and 12000-step rows are the ablations of 2026-12-13 (frame target, two tracks).",
        "car-racing.md",
        (
            "studio report benchmarks/results/carracing_20000/*/ --out /tmp/studio-plots/car-racing-where-memory-pays",
            "python benchmarks/diagnostics/ablations.py --report-only  # benchmarks/results/carracing_ablations/curves.png",
        ),
    ),
    Table(
        "world-model-against-the-copy",
        "World model against the copy",
        "It trains the world model on the next frame and states no figure for how well it predicts.",
        "The world model's next-frame error on the evaluation episodes over the error of copying the current frame "
        '(below 1: it predicts the motion better than "nothing moves"), at the end of a default run.',
        "world-model-target.md",
        (
            "each run's predictions.png (real next frames above, predictions below) needs the trained network: rerun the "
            "row's command to draw it",
        ),
    ),
    Table(
        "orange-selector",
        "Orange selector",
        "The orange selector (5 runs with people): pears rejected 100 % within 20 minutes of their stage; oranges "
        "selected about 80 % after 50 minutes.",
        "The conveyor in simulate with the simulated teacher: the paper's time scale (20 Hz, so 24000 steps are 20 "
        "minutes), then the short course of 6000 + 3000 steps. The rates are the seeds' mean at one evaluation "
        "(the summaries do not keep them per seed).",
        "orange-selector.md",
        (
            "studio report benchmarks/results/conveyor_long --out /tmp/studio-plots/orange-selector",
            "the same for any other row's folder (its returns, and a panel of its success rates)",
        ),
    ),
    Table(
        "learning-in-real-time",
        "Learning in real time",
        "The pendulum is taught in real time at 20 Hz (Fig. 4: about 11 minutes); the human study's sessions lasted at most 500 s.",
        "What the learner gets while `studio serve` runs with the page open (the cost tables that "
        "benchmarks/realtime.py and benchmarks/realtime_learning.py write with --write-costs), and whether a "
        "simulate process keeps up with 20 steps a second.",
        "real-time.md",
    ),
    Table(
        "learning-at-the-real-time-budget",
        "Learning at the real-time budget",
        "Fig. 4 (the pendulum near the oracle by 7000 steps) and Supplement Fig. 3 (mountain car at the oracle's return).",
        "D-COACH and HG-DAgger in simulate, charged the learner costs that serving measures (benchmarks/learning.py, 5 seeds).",
        "learner-budget.md",
        (
            "studio report benchmarks/results/pendulum benchmarks/results/pendulum_hg_dagger --out /tmp/studio-plots/pendulum-budget",
            "studio report benchmarks/results/mountaincar --out /tmp/studio-plots/mountaincar-budget",
        ),
    ),
    Table(
        "robustness-to-mistakes",
        "Robustness to mistakes",
        "Relative corrections forgive a mistaken teacher: in the human study HG-DAgger's wrong demonstrations stay "
        "in its data and hold it back, and D-COACH passes it.",
        "The pendulum, 7000 steps, with one answer in five pointing the wrong way (the step model), and with a "
        "teacher who stops erring at step 3500.",
        "robustness.md",
        (f"{ROBUST} --report-only  # robustness.png", "studio report benchmarks/results/bdcoach_pendulum"),
    ),
    Table(
        "a-teacher-who-answers-late",
        "A teacher who answers late",
        "D-COACH pairs each correction with the step it arrives at; a late teacher is not measured.",
        "Answers 5 steps (250 ms) late, as a person's are, with D-COACH's default pairing and with a credit window "
        "that also labels the steps before (2 seeds each, 2026-12-24).",
        "robustness.md",
        (
            "studio report benchmarks/results/dcoach_step/pend_d0_c6 benchmarks/results/dcoach_step/pend_d5_c1 "
            "benchmarks/results/dcoach_step/pend_d5_c6 benchmarks/results/dcoach_step/pend_adapt --out /tmp/studio-plots/late-pendulum",
            "studio report benchmarks/results/dcoach_step/conv_d5_off benchmarks/results/dcoach_step/conv_d5_on "
            "--out /tmp/studio-plots/late-conveyor",
        ),
    ),
    Table(
        "what-is-taught-stays-taught",
        "What is taught stays taught",
        "Not measured there: the teacher's attention decays (0.6 exp(-3e-4 t)) and the sessions end at 7000 steps.",
        "The pendulum, D-COACH, the paper's decaying teacher for 48000 steps (40 minutes at 20 Hz), in simulate and "
        "in a real-time session: the last evaluation, and how far it lies below the run's best (real time: the "
        "training episodes in tens, normalised). Learning rests once the teacher has been quiet for 600 steps "
        "(`--rest-after`, the default); before it did, the same 40-minute session drifted from about 0.90 to 0.71.",
        "robustness.md",
        ("studio report benchmarks/results/stays_taught/dcoach-rest-s0 --out /tmp/studio-plots/stays-taught",),
    ),
    Table(
        "tasks-studio-did-not-write",
        "Tasks studio did not write",
        "Not in the paper: tasks from outside it, taught with every setting at its default.",
        "gymnasium's lunar lander (its own heuristic as the oracle) and Push-T (a scripted pusher), 5000 steps, "
        "D-COACH beside HG-DAgger; the target is 0.7 normalised by 5000 steps, and a world model that beats copying "
        "the frame (a ratio under 1). The tasks, their oracles and frames: docs/guides/tasks.md.",
        "",
        ("studio report benchmarks/results/new_tasks",),
        sweep=f"{R}/new_tasks",
    ),
    Table(
        "warm-start",
        "Warm start",
        "Not measured there: a world model pretrained on the env without a teacher, as a head start.",
        "The pendulum, D-COACH, 5 seeds: cold, and warm from a world model pretrained on 7000 steps of random exploration.",
        "warm-start.md",
        (
            "studio report benchmarks/results/warm_start/pendulum/cold benchmarks/results/warm_start/pendulum/warm "
            "--out /tmp/studio-plots/warm-start",
        ),
    ),
    Table(
        "human-study-fig-5",
        "Human study, Fig. 5",
        "Fig. 5: 8 people taught the pendulum and mountain car with both methods; every D-COACH policy balanced the "
        "pendulum, half of the HG-DAgger ones did, and 7 of 8 preferred D-COACH.",
        "`studio study` runs such a study and `studio report --study` reports it; benchmarks/human_like.py teaches "
        "through the page with a scripted person: it sees the true state 300 ms late, decides 10 times a second, "
        "holds each press at least 200 ms and attends less as time goes on; 7000 real-time steps (5 min 50 s) of "
        "`studio serve` at its defaults, then the session's last policy evaluated alone. No people's study is recorded yet.",
        "real-time.md",
    ),
)

NEW_TASKS = "studio sweep benchmarks/results/new_tasks/spec.toml --out benchmarks/results/new_tasks --workers 2"
TASK_NAMES = {"lunarlander": "Lunar lander", "pusht": "Push-T"}

CLAIMS = (
    # Fig. 4
    *(
        Claim(
            "pendulum-fig-4",
            f"{NAMES[m]} ends {'highest, near the oracle' if m == 'dcoach' else 'below D-COACH'}",
            "ends highest, near the oracle" if m == "dcoach" else "below D-COACH at 7000 steps",
            (f"{R}/compare_pendulum_3methods/runs/pendulum-{m}-full-*/summary.json",),
            "final",
            f"{CMP3} --out benchmarks/results/compare_pendulum_3methods",
            date="2026-12-24",
            machine=AMD,
            commit="c0eb4c7",
        )
        for m in ("dcoach", "hg_dagger", "dagger")
    ),
    *(
        Claim(
            "pendulum-fig-4",
            f"{NAMES[m]} at step 2000, in the swing-up",
            "behind DAgger and HG-DAgger" if m == "dcoach" else "ahead of D-COACH",
            (f"{R}/compare_pendulum_3methods/runs/pendulum-{m}-full-*/summary.json",),
            "at:2000",
            f"{CMP3} --out benchmarks/results/compare_pendulum_3methods",
            date="2026-12-24",
            machine=AMD,
            commit="c0eb4c7",
        )
        for m in ("dcoach", "hg_dagger", "dagger")
    ),
    *(
        Claim(
            "pendulum-fig-4",
            f"{NAMES[m]} at 7000 steps, 10 seeds",
            "ends highest, near the oracle" if m == "dcoach" else "below D-COACH at 7000 steps",
            (f"{R}/compare_pendulum_sweep/runs/pendulum-{m}-full-*/summary.json",),
            "final",
            CMP10,
            machine=X86,
        )
        for m in ("dcoach", "hg_dagger")
    ),
    # Supplement Fig. 3
    *(
        Claim(
            "mountain-car-supplement-fig-3",
            f"{NAMES[m]} reaches the oracle's return",
            "reaches it (normalised 1)",
            (f"{R}/compare_mountaincar/{m}_full/summary.json",),
            "final",
            f"python benchmarks/compare.py --env mountaincar --methods {'dcoach' if m == 'dcoach' else 'hg_dagger dagger'} --workers 1",
            date="2026-12-13",
            machine=X86,
        )
        for m in ("dagger", "hg_dagger", "dcoach")
    ),
    *(
        Claim(
            "mountain-car-supplement-fig-3",
            f"{NAMES[m]}: first evaluation step at 0.9 of the oracle",
            {"dagger": "the fastest", "hg_dagger": "second", "dcoach": "the slowest"}[m],
            (f"{R}/compare_mountaincar/{m}_full/summary.json",),
            "reach:0.9",
            f"python benchmarks/compare.py --env mountaincar --methods {'dcoach' if m == 'dcoach' else 'hg_dagger dagger'} --workers 1",
            date="2026-12-13",
            machine=X86,
        )
        for m in ("dagger", "hg_dagger", "dcoach")
    ),
    # Table I
    *_table_i(
        "table-i-occluded-car-racing",
        lambda m, a: f"{R}/table1/runs/carracing-{m}-{a}-*/summary.json",
        f"{R}/table1/runs/carracing-dagger-full-*/summary.json",
        [(m, a) for m in ("dcoach", "hg_dagger", "dagger") for a in ("full", "mless")],
        provenance=lambda m, a: {"command": TABLE1},
    ),
    *(  # the curve's mean over its second half beside the last point: car racing's evaluations swing
        Claim(
            "table-i-occluded-car-racing",
            f"{NAMES[m]}-{NAMES[a]}, mean of the evaluations 12000-20000 (normalised, not x DAgger-Full)",
            "-",
            (f"{R}/table1/runs/carracing-{m}-{a}-*/summary.json",),
            "mean:12000-20000",
            TABLE1,
        )
        for m in ("dcoach", "hg_dagger", "dagger")
        for a in ("full", "mless")
    ),
    *_table_i(
        "table-i-at-6000-steps",
        lambda m, a: f"{R}/carracing_full_mless/{FULL_MLESS[m]}{a}/summary.json",
        f"{R}/carracing_full_mless/dagger_full/summary.json",
        [("dcoach", "full"), ("dcoach", "mless"), ("hg_dagger", "full"), ("hg_dagger", "mless"), ("dagger", "full"), ("dagger", "mless")],
        provenance=lambda m, a: {
            "command": CAR6000.format(m=m, a=a) + " --out benchmarks/results/carracing_full_mless/" + FULL_MLESS[m] + a,
            "date": {"dcoach": "2026-12-21", "hg_dagger": "2026-12-21", "dagger": "2026-12-24"}[m],
            "machine": AMD,
            "commit": {"dcoach": "f2b65df", "hg_dagger": "", "dagger": "c0eb4c7"}[m],
        },
    ),
    *_table_i(
        "table-i-at-6000-steps",
        lambda m, a: f"{R}/compare_carracing/{m}_{a}/summary.json",
        f"{R}/compare_carracing/dagger_full/summary.json",
        [("dcoach", "dpl"), ("hg_dagger", "dpl"), ("dagger", "dpl")],
        provenance=lambda m, a: {"command": CAR2013.format(m=m), "date": "2026-12-13", "machine": X86},
    ),
    # car racing: memory
    *(
        Claim(
            "car-racing-where-memory-pays",
            f"D-COACH-{NAMES[a]}, 20000 steps, mean over 12000-20000",
            "Full ahead of M-less" if a == "full" else "below Full",
            (f"{R}/carracing_20000/{a}_s*/summary.json",),
            "mean:12000-20000",
            CAR20000.format(a=a) + f" --out benchmarks/results/carracing_20000/{a}_sS",
            date="2026-12-24",
            machine=AMD,
            commit="c0eb4c7",
        )
        for a in ("full", "mless")
    ),
    Claim(
        "car-racing-where-memory-pays",
        "D-COACH-Full, 6000 steps (the paper's network)",
        "0.97 x DAgger-Full",
        (f"{R}/compare_carracing/dcoach_full/summary.json",),
        "final",
        "python benchmarks/compare.py --env carracing --archs full --seeds 3 --workers 2 --steps 6000 --eval-every 2000 -- --eval-episodes 2",
        date="2026-12-13",
        machine=X86,
    ),
    Claim(
        "car-racing-where-memory-pays",
        "D-COACH-Full without the executed actions into the LSTM, 6000 steps",
        "not in the paper",
        (f"{R}/carracing_ablations/dcoach_full_noactions/summary.json",),
        "final",
        "python benchmarks/diagnostics/ablations.py --only dcoach_full_noactions",
        date="2026-12-13",
        machine=X86,
    ),
    Claim(
        "car-racing-where-memory-pays",
        "D-COACH-Full with 6.7x the world-model training, 6000 steps",
        "not in the paper",
        (f"{R}/carracing_ablations/dcoach_full_wm1/summary.json",),
        "final",
        "python benchmarks/diagnostics/ablations.py --only dcoach_full_wm1",
        date="2026-12-13",
        machine=X86,
    ),
    Claim(
        "car-racing-where-memory-pays",
        "D-COACH-M-less, 6000 steps",
        "0.76 x DAgger-Full",
        (f"{R}/compare_carracing/dcoach_mless/summary.json",),
        "final",
        "python benchmarks/compare.py --env carracing --methods dcoach --archs mless --seeds 3 --workers 2 --steps 6000 "
        "--eval-every 2000 -- --eval-episodes 2",
        date="2026-12-13",
        machine=X86,
    ),
    *(
        Claim(
            "car-racing-where-memory-pays",
            f"D-COACH-{NAMES[a]}, 12000 steps",
            "Full ahead of M-less" if a == "full" else "below Full",
            (f"{R}/carracing_ablations/dcoach_{a}_12k/summary.json",),
            "final",
            f"python benchmarks/diagnostics/ablations.py --only dcoach_{a}_12k",
            date="2026-12-13",
            machine=X86,
        )
        for a in ("full", "mless")
    ),
    # world model quality
    Claim(
        "world-model-against-the-copy",
        "Pendulum, frame target, at 7000 steps (all three methods)",
        "-",
        (f"{R}/compare_pendulum_3methods/runs/*/summary.json",),
        "wm_copy",
        f"{CMP3} --out benchmarks/results/compare_pendulum_3methods",
        date="2026-12-24",
        machine=AMD,
        commit="c0eb4c7",
    ),
    Claim(
        "world-model-against-the-copy",
        "Car racing, motion target, D-COACH-Full at 6000 steps",
        "-",
        (f"{R}/carracing_full_mless/full/summary.json",),
        "wm_copy",
        CAR6000.format(m="dcoach", a="full") + " --out benchmarks/results/carracing_full_mless/full",
        date="2026-12-21",
        machine=AMD,
        commit="f2b65df",
    ),
    Claim(
        "world-model-against-the-copy",
        "Car racing, motion target, HG-DAgger-Full at 6000 steps",
        "-",
        (f"{R}/carracing_full_mless/hg_full/summary.json",),
        "wm_copy",
        CAR6000.format(m="hg_dagger", a="full") + " --out benchmarks/results/carracing_full_mless/hg_full",
        date="2026-12-21",
        machine=AMD,
    ),
    # orange selector
    Claim(
        "orange-selector",
        "Oranges after 15000 steps of their stage (12.5 minutes)",
        "about 0.8 after 50 minutes",
        (f"{R}/conveyor_long/summary.json",),
        "rate:orange_selection_rate@15000",
        "studio simulate --env conveyor --method dcoach --stages orange:15000,pear:10000 --steps 25000 --seeds 2 --workers 2 "
        "--eval-episodes 5 --eval-every 1000 --lambda 1e-4 --out benchmarks/results/conveyor_long",
        date="2026-12-24",
        machine=AMD,
        commit="203e249",
    ),
    Claim(
        "orange-selector",
        "Pears after 24000 steps of their stage (20 minutes)",
        "1.00 within 20 minutes",
        (f"{R}/dcoach_step/pear_long/summary.json",),
        "rate:pear_rejection_rate@30000",
        "studio simulate --env conveyor --method dcoach --stages orange:6000,pear:24000 --steps 30000 --seeds 2 --workers 2 "
        "--eval-episodes 5 --eval-every 1000 --lambda 1e-4 --out benchmarks/results/dcoach_step/pear_long",
        date="2026-12-24",
        machine=AMD,
    ),
    Claim(
        "orange-selector",
        "D-COACH, oranges at the end of a 6000-step first stage",
        "about 0.8 after 50 minutes",
        (f"{R}/conveyor_head_start/held/summary.json",),
        "rate:orange_selection_rate@6000",
        CONVEYOR.format(m="dcoach") + " --seeds 5 --workers 2 --stage-head-start held --out benchmarks/results/conveyor_head_start/held",
        date="2026-12-24",
        machine=AMD,
        commit="e0895ac",
    ),
    Claim(
        "orange-selector",
        "D-COACH, pears after 3000 more steps",
        "1.00 within 20 minutes",
        (f"{R}/conveyor_head_start/held/summary.json",),
        "rate:pear_rejection_rate@9000",
        CONVEYOR.format(m="dcoach") + " --seeds 5 --workers 2 --stage-head-start held --out benchmarks/results/conveyor_head_start/held",
        date="2026-12-24",
        machine=AMD,
        commit="e0895ac",
    ),
    Claim(
        "orange-selector",
        "HG-DAgger, oranges at the end of a 6000-step first stage",
        "not measured",
        (f"{R}/conveyor_hg_dagger/s*/summary.json",),
        "rate:orange_selection_rate@6000",
        CONVEYOR.format(m="hg_dagger") + " --seeds 2 --workers 2 --out benchmarks/results/conveyor_hg_dagger/s01, then "
        "--seeds 3 --first-seed 2 --out benchmarks/results/conveyor_hg_dagger/s234",
        date="2026-12-24",
        machine=AMD,
        commit="a181694",
    ),
    Claim(
        "orange-selector",
        "M-less, oranges over steps 4000-6000 (it cannot remember the hidden orange)",
        "not measured",
        (f"{R}/conveyor_mless/summary.json",),
        "rate:orange_selection_rate@4000-6000",
        "studio simulate --env conveyor --method dcoach --arch mless --stages orange:6000 --steps 6000 --seeds 4 --workers 2 "
        "--eval-episodes 5 --eval-every 500 --out benchmarks/results/conveyor_mless",
        date="2026-12-21",
        machine=AMD,
    ),
    Claim(
        "orange-selector",
        "Pears after 3000 steps, the world model carried over from the first stage",
        "the second controller reuses the world model",
        (f"{R}/conveyor_stages/summary.json",),
        "rate:pear_rejection_rate@9000",
        CONVEYOR.format(m="dcoach") + " --seeds 5 --workers 2 --out benchmarks/results/conveyor_stages",
        date="2026-12-21",
        machine=AMD,
        commit="1719aee",
    ),
    Claim(
        "orange-selector",
        "Pears after 3000 steps, the world model relearned at the switch",
        "not measured",
        (f"{R}/conveyor_reset/summary.json",),
        "rate:pear_rejection_rate@9000",
        CONVEYOR.format(m="dcoach") + " --seeds 4 --workers 2 --stage-world-model reset --out benchmarks/results/conveyor_reset",
        date="2026-12-22",
        machine=AMD,
        commit="1719aee",
    ),
    Claim(
        "orange-selector",
        "D-COACH with the oracle's action as each correction's label, oranges at 6000",
        "not measured (no person gives such labels)",
        (f"{R}/conveyor_labels/exact_r1/summary.json", f"{R}/conveyor_labels/exact_r1_s234/summary.json"),
        "rate:orange_selection_rate@6000",
        f"{FIRST_STAGE} --exact-labels on --replay-every 1 --out benchmarks/results/conveyor_labels/exact_r1, then the same "
        "with --seeds 3 --first-seed 2",
        date="2026-12-24",
        machine=AMD,
    ),
    # real time
    Claim(
        "learning-in-real-time",
        "World-model iterations per step while `studio teach` corrects a served session",
        "the paper's GPU trained 1.25 a step",
        (f"{R}/learner_costs/*-teach.json", f"{R}/learner_costs/*-teach-s1?.json"),
        "field:measured.wm_updates_per_step",
    ),
    Claim(
        "learning-in-real-time",
        "World-model iterations per step while a key is held in the page",
        "the paper's GPU trained 1.25 a step",
        (f"{R}/learner_costs/amd-epyc-2026-12-21.json", f"{R}/learner_costs/amd-epyc-2026-12-21-fused.json"),
        "field:measured.wm_updates_per_step",
    ),
    Claim(
        "learning-in-real-time",
        "Simulate steps per second, one process alone (real time is 20)",
        "-",
        (f"{R}/speed/summary.json",),
        "field:steps_per_second",
        "studio simulate --env pendulum --method dcoach --arch full --steps 3500 --eval-every 500 --seeds 1 --workers 1 "
        "--out benchmarks/results/speed",
        date="2026-12-13",
        machine=X86,
    ),
    Claim(
        "learning-in-real-time",
        "Taught in real time by `studio teach`, 7000 steps, normalised",
        "near the oracle after 7000 steps",
        (f"{R}/realtime_learning/*/summary.json",),
        "final",
        "python benchmarks/realtime_learning.py --steps 7000 --seed N --out benchmarks/results/realtime_learning/seed-N",
    ),
    Claim(
        "learning-in-real-time",
        "Control-loop period, p99 (ms; the period is 50)",
        "-",
        (f"{R}/realtime/*.json",),
        "field:period_p99_ms",
        "python benchmarks/realtime.py --seconds 60 --memory-seconds 60 --floor-seconds 10 --json --no-record "
        "> benchmarks/results/realtime/NAME.json",
    ),
    Claim(
        "learning-in-real-time",
        "Key press to the step it corrects, p99 (ms)",
        "-",
        (f"{R}/realtime/*.json",),
        "field:key_to_step_p99_ms",
        "python benchmarks/realtime.py --seconds 60 --memory-seconds 60 --floor-seconds 10 --json --no-record "
        "> benchmarks/results/realtime/NAME.json",
    ),
    # learning at the budget
    Claim(
        "learning-at-the-real-time-budget",
        "Pendulum, D-COACH at 3500 steps",
        "-",
        (f"{R}/pendulum/summary.json",),
        "at:3500",
        LEARNING,
        date="2026-12-21",
        machine=AMD,
    ),
    Claim(
        "learning-at-the-real-time-budget",
        "Pendulum, D-COACH at 7000 steps",
        "near the oracle",
        (f"{R}/pendulum/summary.json",),
        "final",
        LEARNING,
        date="2026-12-21",
        machine=AMD,
    ),
    Claim(
        "learning-at-the-real-time-budget",
        "Pendulum, HG-DAgger at 3500 steps",
        "ahead of D-COACH in the swing-up",
        (f"{R}/pendulum_hg_dagger/summary.json",),
        "final",
        LEARNING,
        date="2026-12-21",
        machine=AMD,
    ),
    Claim(
        "learning-at-the-real-time-budget",
        "Mountain car, D-COACH at 2000 steps",
        "reaches the oracle's return",
        (f"{R}/mountaincar/summary.json",),
        "final",
        LEARNING,
        date="2026-12-21",
        machine=AMD,
    ),
    Claim(
        "learning-at-the-real-time-budget",
        "Mountain car, D-COACH: first evaluation step at 0.9 of the oracle",
        "about 1750",
        (f"{R}/mountaincar/summary.json",),
        "reach:0.9",
        LEARNING,
        date="2026-12-21",
        machine=AMD,
    ),
    # robustness
    *(
        Claim(
            "robustness-to-mistakes",
            f"{NAMES[m]}, {label}",
            paper,
            (f"{R}/robustness_pendulum/pendulum/{m}-step-{cell}/summary.json",),
            "final",
            ROBUST,
            date="2026-12-15",
            machine=X86,
        )
        for m in ("dcoach", "hg_dagger")
        for label, cell, paper in (
            ("no mistakes", "p0", "-"),
            ("one answer in five wrong", "p0.2", "D-COACH forgives them" if m == "dcoach" else "held back by them"),
            ("wrong until step 3500, then right", "p0.2-until3500", "D-COACH recovers" if m == "dcoach" else "-"),
        )
    ),
    *(
        Claim(
            "robustness-to-mistakes",
            f"BD-COACH, {label}",
            "not in the paper",
            (f"{R}/bdcoach_pendulum/runs/pendulum-bdcoach-full-*/summary.json",),
            "final",
            BDCOACH,
            where=(("teacher.error_prob", prob),),
        )
        for label, prob in (("no mistakes", 0.0), ("one answer in five wrong", 0.2))
    ),
    # a late teacher
    Claim(
        "a-teacher-who-answers-late",
        "Pendulum, an on-time teacher, credit window of 6 steps",
        "-",
        (f"{R}/dcoach_step/pend_d0_c6/summary.json",),
        "final",
        f"{PENDULUM2} --credit-steps 6",
        date="2026-12-24",
        machine=AMD,
    ),
    Claim(
        "a-teacher-who-answers-late",
        "Pendulum, answers 5 steps late, the paper's pairing",
        "-",
        (f"{R}/dcoach_step/pend_d5_c1/summary.json",),
        "final",
        f"{PENDULUM2} --delay 5",
        date="2026-12-24",
        machine=AMD,
    ),
    Claim(
        "a-teacher-who-answers-late",
        "Pendulum, answers 5 steps late, credit window of 6 steps",
        "-",
        (f"{R}/dcoach_step/pend_d5_c6/summary.json",),
        "final",
        f"{PENDULUM2} --delay 5 --credit-steps 6",
        date="2026-12-24",
        machine=AMD,
    ),
    Claim(
        "a-teacher-who-answers-late",
        "Pendulum, an on-time teacher, adaptive error magnitude",
        "-",
        (f"{R}/dcoach_step/pend_adapt/summary.json",),
        "final",
        f"{PENDULUM2} --adaptive-error on",
        date="2026-12-24",
        machine=AMD,
    ),
    *(
        Claim(
            "a-teacher-who-answers-late",
            f"Pendulum, answers 6 steps (300 ms) late, {NAMES[m]} labelling the step it judged (--reaction-steps 6)",
            "-",
            (f"{R}/late_pendulum/runs/pendulum-{m}-full-*/summary.json",),
            "final",
            LATE,
            where=(("method", m),),
        )
        for m in ("dcoach", "bdcoach")
    ),
    *(
        Claim(
            "a-teacher-who-answers-late",
            f"Conveyor first stage, answers 5 steps late, {label}: oranges over 4000-6000",
            "-",
            (f"{R}/dcoach_step/conv_d5_{flag}/summary.json",),
            "rate:orange_selection_rate@4000-6000",
            f"{FIRST_STAGE} --alpha 0.9 --lambda 1e-4 --delay 5 --adaptive-error {flag}",
            date="2026-12-24",
            machine=AMD,
        )
        for label, flag in (("fixed error magnitude", "off"), ("adaptive error magnitude", "on"))
    ),
    # warm start
    *(
        Claim(
            "warm-start",
            f"{kind.capitalize()}: first evaluation step at 0.8 of the oracle",
            "-",
            (f"{R}/warm_start/pendulum/{kind}/summary.json",),
            "reach:0.8",
            WARM,
            date="2026-12-16",
            machine=AMD,
            commit="d6d6ba8",
        )
        for kind in ("cold", "warm")
    ),
    *(
        Claim(
            "warm-start",
            f"{kind.capitalize()}: at 7000 steps",
            "-",
            (f"{R}/warm_start/pendulum/{kind}/summary.json",),
            "final",
            WARM,
            date="2026-12-16",
            machine=AMD,
            commit="d6d6ba8",
        )
        for kind in ("cold", "warm")
    ),
    # the human study
    Claim("human-study-fig-5", "People teaching the pendulum: D-COACH policies that balance it", "8 of 8", (), command=STUDY),
    Claim("human-study-fig-5", "People teaching the pendulum: HG-DAgger policies that balance it", "4 of 8", (), command=STUDY),
    Claim("human-study-fig-5", "People who prefer D-COACH", "7 of 8", (), command=STUDY),
    *(
        Claim(
            "human-study-fig-5",
            f"A scripted person through the page, {NAMES[m]}, pendulum, normalised" + (f", {what}" if what else ""),
            "-",
            (f"{R}/human_like/*/summary.json",),
            "final",
            f"python benchmarks/human_like.py --method {m}{flag} --seed N --out benchmarks/results/human_like/{m}{suffix}-seed-N",
            where=(("method", m), ("options.reaction_ms", reaction), ("options.error_prob", wrong)),
        )
        for m, what, flag, suffix, reaction, wrong in (
            ("dcoach", "", "", "", 300.0, 0.0),
            ("hg_dagger", "", "", "", 300.0, 0.0),
            ("dcoach", "500 ms late", " --reaction-ms 500", "-500ms", 500.0, 0.0),
            ("dcoach", "20 % of presses the wrong way", " --error-prob 0.2", "-err20", 300.0, 0.2),
            ("bdcoach", "20 % of presses the wrong way", " --error-prob 0.2", "-err20", 300.0, 0.2),
        )
    ),
    Claim(
        "human-study-fig-5",
        "A scripted person through the page, D-COACH, pendulum, normalised, 20 % of presses the wrong way, "
        "each taken back with Backspace 0.7 s after it",
        "-",
        (f"{R}/human_like_undo/dcoach-err20-undo-s*/summary.json",),
        "final",
        "python benchmarks/human_like.py --method dcoach --error-prob 0.2 --undo-prob 1 --seed N "
        "--out benchmarks/results/human_like_undo/dcoach-err20-undo-sN",
    ),
    *(
        Claim(
            "what-is-taught-stays-taught",
            f"Simulate, 48000 steps, learning rests when quiet: {what}",
            "-",
            (f"{R}/stays_taught/dcoach-rest-s*/summary.json",),
            read,
            "studio simulate --env pendulum --steps 48000 --seeds 1 --first-seed N --eval-every 4000 --eval-episodes 5 "
            "--out benchmarks/results/stays_taught/dcoach-rest-sN",
            date="2026-12-25",
            machine=AMD,
            commit="5663d39",
        )
        for what, read in (("the last evaluation", "final"), ("the best evaluation less the last", "drop"))
    ),
    *(
        Claim(
            "what-is-taught-stays-taught",
            f"Real time, 40 minutes, the page open, `studio teach`: {what}",
            "-",
            (f"{R}/stays_taught/serve-rest-s*/summary.json",),
            read,
            "python benchmarks/realtime_learning.py --steps 48000 --no-simulate --seed N --out benchmarks/results/stays_taught/serve-rest-sN",
            date="2026-12-25",
            machine=AMD,
            commit="5663d39",
        )
        for what, read in (
            ("the final policy", "final"),
            ("the best ten training episodes", "field:best_window_normalized"),
            ("the last ten training episodes", "field:last_window_normalized"),
        )
    ),
    *(
        Claim(
            "tasks-studio-did-not-write",
            f"{TASK_NAMES[env]}, {NAMES[m]} at 5000 steps"
            if read == "final"
            else f"{TASK_NAMES[env]}, {NAMES[m]}: world model over copying the frame",
            "-",
            (f"{R}/new_tasks/runs/{env}-{m}-full-*/summary.json",),
            read,
            NEW_TASKS,
            where=(("env", env), ("method", m)),
        )
        for env in ("lunarlander", "pusht")
        for m in ("dcoach", "hg_dagger")
        for read in ("final", "wm_copy")
    ),
    Claim(
        "tasks-studio-did-not-write",
        "Lunar lander, DAgger (the oracle labels every step) at 15000 steps",
        "-",
        (f"{R}/new_task_probes/lunarlander-dagger-15000-s0/summary.json",),
        "final",
        "studio simulate --env lunarlander --method dagger --steps 15000 --eval-every 2500 --seeds 1 --rest-after 0 "
        f"--out {R}/new_task_probes/lunarlander-dagger-15000-s0",
    ),
    *(
        Claim(
            "tasks-studio-did-not-write",
            f"{TASK_NAMES[env]}, D-COACH with keypoints (`--encoder keypoints{' --wm-target ' + target if target != 'frame' else ''}`)"
            + (" at 5000 steps" if read == "final" else ": world model over copying the frame"),
            "-",
            (f"{R}/keypoints/{env}-dcoach-kp-{target}-s0/summary.json",),
            read,
            f"studio simulate --env {env} --steps 5000 --eval-every 1000 --seeds 1 --encoder keypoints --wm-target {target} "
            f"--rest-after 0 --out {R}/keypoints/{env}-dcoach-kp-{target}-s0",
        )
        for env, target in (("pusht", "frame"), ("pusht", "warp"), ("lunarlander", "frame"))
        for read in ("final", "wm_copy")
    ),
    *(
        Claim(
            "tasks-studio-did-not-write",
            f"{TASK_NAMES[env]}, {what} at 5000 steps",
            "-",
            (f"{R}/new_task_probes/{run}/summary.json",),
            "final",
            f"studio simulate --env {env} {flags} --steps 5000 --eval-every 1000 --seeds 1 --rest-after 0 --out {R}/new_task_probes/{run}",
        )
        for env, what, flags, run in (
            ("lunarlander", "DAgger (the oracle labels every step)", "--method dagger", "lunarlander-dagger-s0"),
            ("lunarlander", "DAgger, M-less", "--method dagger --arch mless", "lunarlander-dagger-mless-s0"),
            (
                "lunarlander",
                "DAgger with a 5000-sample buffer",
                "--method dagger --imitation-buffer 5000",
                "lunarlander-dagger-imitationbuffer5000-s0",
            ),
            ("lunarlander", "DAgger with keypoints", "--method dagger --encoder keypoints", "lunarlander-dagger-encoderkeypoints-s0"),
            (
                "lunarlander",
                "DAgger, DPL (the policy loss trains the whole network)",
                "--method dagger --arch dpl",
                "lunarlander-dagger-dpl-s0",
            ),
            (
                "lunarlander",
                "DAgger, 2000 fits after each episode",
                "--method dagger --imitation-iterations 2000",
                "lunarlander-dagger-iterations2000-s0",
            ),
            ("pusht", "DAgger (the oracle labels every step)", "--method dagger", "pusht-dagger-s0"),
            (
                "pusht",
                "D-COACH with e 0.2 and a dead band of 0.2 (the CLIC authors' Push-T)",
                "--error-magnitude 0.2 --deadband 0.2",
                "pusht-dcoach-e02-s0",
            ),
        )
    ),
    Claim(
        "tasks-studio-did-not-write",
        "The plug-in example (examples/dot_on_rail.py), D-COACH at 3000 steps, every default",
        "-",
        (f"{R}/new_task_probes/dot_on_rail-dcoach-s0/summary.json",),
        "final",
        "cd examples && studio simulate --env dot_on_rail:DotOnRail-v0 --oracle dot_on_rail:oracle --steps 3000 --eval-every 500 "
        f"--seeds 1 --out ../{R}/new_task_probes/dot_on_rail-dcoach-s0",
    ),
)


# -- reading the files ---------------------------------------------------------------------------


def _normalize(value: float, summary: dict) -> float:
    oracle, random = summary["oracle_return"], summary["random_return"]
    return (value - random) / (oracle - random if abs(oracle - random) > 1e-9 else 1.0)


def _lookup(data: dict, path: str):
    for key in path.split("."):
        if not isinstance(data, dict) or key not in data:
            return None
        data = data[key]
    return data


def _config_value(summary: dict, field: str):
    """A config value of a summary: from its recorded config, else from the summary itself."""
    value = _lookup(summary.get("config") or {}, field)
    return _lookup(summary, field) if value is None else value


def _matches(summary: dict, where) -> bool:
    return all(_config_value(summary, field) == value for field, value in where)


def _paths(claim: Claim) -> list[Path]:
    found = {path for pattern in claim.files for path in ROOT.glob(pattern) if _present(path)}
    return sorted(found, key=lambda p: p.relative_to(ROOT).as_posix())


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def per_seed(path: Path, summary: dict) -> dict[int, dict[int, dict]]:
    """{seed: {step: curves.csv row}}: each seed's evaluations, or the summary's curve for one seed."""
    csv_path = path.parent / "curves.csv"
    if _present(csv_path):
        seeds: dict[int, dict[int, dict]] = {}
        with open(csv_path, newline="") as f:
            for row in csv.DictReader(f):
                seeds.setdefault(int(row["seed"]), {})[int(row["step"])] = row
        return seeds
    if len(summary.get("seeds", [])) == 1 and summary.get("curve"):
        return {summary["seeds"][0]: {p["step"]: {"return": p["return_mean"]} for p in summary["curve"]}}
    return {}


@dataclass(frozen=True)
class Figure:
    """What one claim's files say: the per-seed (or per-file) values and a note."""

    values: tuple[float, ...] = ()
    mean: float | None = None  # where there are no per-seed values (a rate pooled over seeds)
    never: int = 0  # reach: seeds that never got there
    note: str = ""
    kind: str = "number"  # number or step


def _steps_range(text: str) -> tuple[int, int]:
    low, _, high = text.partition("-")
    return int(low), int(high or low)


def read_figure(claim: Claim, summaries: list[tuple[Path, dict]]) -> Figure:
    kind, _, argument = claim.read.partition(":")
    if kind == "field":
        values = [v for _, data in summaries if isinstance(v := _lookup(data, argument), (int, float))]
        return Figure(values=tuple(float(v) for v in values))
    if kind == "rate":
        name, _, steps = argument.partition("@")
        low, high = _steps_range(steps)
        total, weight = 0.0, 0
        for _, summary in summaries:
            points = [p[name] for p in summary["curve"] if low <= p["step"] <= high and p.get(name) is not None]
            if not points:
                raise ValueError(f"{claim.claim}: no {name} between steps {low} and {high}")
            total += sum(points) / len(points) * len(summary["seeds"])
            weight += len(summary["seeds"])
        return Figure(mean=total / weight if weight else None, note="the seeds' mean")
    values, never = [], 0
    for path, summary in summaries:
        for seed, points in sorted(per_seed(path, summary).items()):
            steps = sorted(points)
            normalized = {step: _normalize(float(points[step]["return"]), summary) for step in steps}
            if kind in ("final", "table_i"):
                values.append(normalized[steps[-1]])
            elif kind == "at":
                step = int(argument)
                if step not in normalized:
                    raise ValueError(f"{claim.claim}: {path} has no evaluation at step {step}")
                values.append(normalized[step])
            elif kind == "mean":
                low, high = _steps_range(argument)
                window = [v for step, v in normalized.items() if low <= step <= high]
                values.append(sum(window) / len(window))
            elif kind == "reach":
                first = next((step for step in steps if step > 0 and normalized[step] >= float(argument)), None)
                if first is None:
                    never += 1
                else:
                    values.append(float(first))
            elif kind == "drop":  # how far the last evaluation lies below the best one
                values.append(max(normalized.values()) - normalized[steps[-1]])
            elif kind == "wm_copy":
                row = points[steps[-1]]
                values.append(float(row["wm_eval_loss"]) / float(row["copy_eval_loss"]))
            else:
                raise ValueError(f"{claim.claim}: unknown read {claim.read!r}")
    note = ""
    if kind == "table_i" and summaries:
        note = _vs_reference(argument, summaries)
    return Figure(values=tuple(values), never=never, note=note, kind="step" if kind == "reach" else "number")


def _final_returns(paths: list[Path]) -> tuple[list[float], dict | None]:
    returns, first = [], None
    for path in paths:
        summary = _load(path)
        first = first or summary
        for _, points in sorted(per_seed(path, summary).items()):
            returns.append(float(points[max(points)]["return"]))
    return returns, first


def _vs_reference(pattern: str, summaries: list[tuple[Path, dict]]) -> str:
    """Table I's ratio, (R - R_random) / (R_ref - R_random), R and R_ref the mean final returns."""
    reference, ref_summary = _final_returns(sorted(p for p in ROOT.glob(pattern) if _present(p)))
    if not reference:
        return "DAgger-Full not finished: no ratio yet"
    ours, _ = _final_returns([path for path, _ in summaries])
    random = ref_summary["random_return"]
    ref_mean, our_mean = sum(reference) / len(reference), sum(ours) / len(ours)
    ref_normalized = _normalize(ref_mean, ref_summary)
    if ref_normalized < 0.05:
        return f"DAgger-Full at {ref_normalized:.3f}, next to random: no ratio"
    return f"{(our_mean - random) / (ref_mean - random):.2f} x DAgger-Full"


def _sweep_counts(claim: Claim) -> tuple[int, int] | None:
    """(finished, planned) runs of the sweep a claim's glob points into, or None if it is not a sweep's."""
    for pattern in claim.files:
        if "/runs/" not in pattern:
            continue
        folder, rest = pattern.split("/runs/", 1)
        sweep_file = ROOT / folder / "sweep.json"
        if not _present(sweep_file):
            continue
        sweep = _load(sweep_file)
        name_pattern = rest.split("/", 1)[0]
        planned = finished = 0
        for entry in sweep["configurations"]:
            values = {**sweep.get("base", {}), **entry["point"], "method": entry["method"], "model.arch": entry["arch"]}
            if not all(values.get(field) == value for field, value in claim.where):
                continue
            for run in entry["runs"]:
                if fnmatch.fnmatch(run["name"], name_pattern):
                    planned += 1
                    finished += _present(ROOT / folder / "runs" / run["name"] / "summary.json")
        return finished, planned
    return None


def _recorded(claim: Claim, summaries: list[tuple[Path, dict]]) -> str:
    """commit, date, machine: what the files record, else what the lab notebook did."""
    dates, machines, commits = set(), set(), set()
    for path, data in summaries:
        run = path.parent / "run.json"
        if _present(run):
            dates.add(_load(run).get("finished", "")[:10])
        measured = data.get("measured") if isinstance(data.get("measured"), dict) else data
        dates.add(str(measured.get("date") or "")[:10])
        machines.add(str(measured.get("machine") or ""))
        commits.add(str(measured.get("git_commit") or "")[:7])

    def pick(found: set, noted: str) -> str:
        found = sorted(v for v in found if v)
        if not found:
            return noted
        return found[0] if len(found) == 1 else f"{found[0]} to {found[-1]}"

    parts = [pick(commits, claim.commit), pick(dates, claim.date), pick(machines, claim.machine)]
    return ", ".join(p for p in parts if p) or "-"


def _command(claim: Claim, summaries: list[tuple[Path, dict]]) -> str:
    if claim.command:
        return claim.command
    found = []
    for _, data in summaries:
        measured = data.get("measured") if isinstance(data.get("measured"), dict) else data
        if measured.get("command") and measured["command"] not in found:
            found.append(measured["command"])
    return "; ".join(found)


# -- the page ------------------------------------------------------------------------------------


def _number(value: float, digits: int = 3) -> str:
    if abs(value) >= 100:
        return f"{value:.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.{digits}f}"


def render_figure(figure: Figure) -> str:
    if figure.kind == "step":
        values = [int(v) for v in figure.values]
        if not values:
            return f"never ({figure.never} of {figure.never} seeds)"
        text = f"{sum(values) / len(values):.0f}" if len(values) > 1 else f"{values[0]}"
        if len(values) > 1:
            text += f" [{min(values)}, {max(values)}]"
        return text + (f"; never on {figure.never} of {figure.never + len(values)} seeds" if figure.never else "")
    if figure.mean is not None:
        text = f"**{_number(figure.mean)}**"
    else:
        values = figure.values
        text = f"**{_number(sum(values) / len(values))}**"
        if len(values) > 1:
            text += f" [{_number(min(values), 2)}, {_number(max(values), 2)}]"
    return text + (f" ({figure.note})" if figure.note else "")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _code(text: str) -> str:
    return f"`{text}`" if text else "-"


def _files_cell(claim: Claim, site: bool) -> str:
    cells = []
    for pattern in claim.files:
        if site:
            cells.append(_code(pattern))
            continue
        folder = pattern.split("*", 1)[0].rsplit("/", 1)[0] if "*" in pattern else pattern.rsplit("/", 1)[0]
        cells.append(f"[`{pattern}`]({folder})" if _folder_present(ROOT / folder) else _code(pattern))
    return "<br>".join(cells) or "-"


def _slugs(title: str) -> set[str]:
    """The heading's anchor as GitHub and as mkdocs (Python-Markdown's toc) write it."""
    github = re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
    mkdocs = re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", title).strip().lower())
    return {github, mkdocs}


def row(claim: Claim, site: bool) -> tuple[str, bool]:
    """A claim's table row, and whether any summary was found for it."""
    loaded = [(path, _load(path)) for path in _paths(claim)]
    summaries = [(path, data) for path, data in loaded if _matches(data, claim.where)]
    counts = _sweep_counts(claim)
    if summaries:
        figure = read_figure(claim, summaries)
        ours = render_figure(figure)
        seeds = len(figure.values) + figure.never if figure.mean is None else sum(len(s["seeds"]) for _, s in summaries)
        seeds_text = str(seeds) if counts is None or counts[0] == counts[1] else f"{counts[0]} of {counts[1]}"
    elif counts is not None:
        ours, seeds_text = f"no run finished yet ({counts[1]} planned)", f"0 of {counts[1]}"
    else:
        ours, seeds_text = "no recorded summary yet", "-"
    cells = [
        claim.claim,
        claim.paper,
        ours,
        seeds_text,
        _files_cell(claim, site),
        _code(_command(claim, summaries)),
        _recorded(claim, summaries),
    ]
    return "| " + " | ".join(_cell(c) if i != 4 else c for i, c in enumerate(cells)) + " |", bool(summaries)


def page(site: bool) -> str:
    history = "history/" if site else "docs/history/"
    lines = [
        "# Results",
        "",
        "What studio's runs show today, claim by claim, beside the paper's figure. This page is written by "
        "`python benchmarks/results.py` from the summaries recorded under `benchmarks/results/` (each run's "
        "summary.json and curves.csv); no figure on it is typed by hand, and tests/test_results.py fails when it "
        "is out of date. How each question was worked out, and the dead ends, are in the "
        + (f"[lab notebook]({history}index.md)." if site else f"lab notebook, [{history}]({history}index.md)."),
        "",
        "Normalised returns: (R - R_random) / (R_oracle - R_random), 0 the uniform-random policy and 1 the "
        "oracle teacher, R the mean return of a seed's evaluation episodes. **Ours** is the mean over seeds "
        "and [min, max] the seeds' range; *seeds* counts the seeds behind it (for a sweep still running: "
        "finished of planned). *Recorded* is the commit, date and machine, from the run's own files where "
        "they hold them, otherwise as the lab notebook noted them. The machines are shared 2-core CPUs, and "
        "the paper's runs used a GPU and more repetitions, so read differences of a few hundredths as noise.",
        "",
        "Plots are not kept in git. `studio simulate` draws each run's curves.png and predictions.png; "
        "`studio report RUN [RUN ...] --out OUT` draws the curves of recorded runs again from their "
        "summary.json (one plot for several runs), and `studio report SWEEP` does it for a sweep folder. "
        "predictions.png needs the trained network, so only rerunning the command redraws it. Each table "
        "names the commands for its plots.",
        "",
    ]
    toc = [f"- [{table.title}](#{table.anchor})" for table in TABLES]
    lines += toc + [""]
    missing = []
    for table in TABLES:
        slugs = _slugs(table.title)
        if slugs != {table.anchor}:
            raise ValueError(f"table {table.title!r}: its heading's anchors are {sorted(slugs)}, not {table.anchor!r}")
        claims = [c for c in CLAIMS if c.table == table.anchor]
        if not claims:
            raise ValueError(f"table {table.anchor}: no claims")
        lines += [f"## {table.title}", "", f"**Paper.** {table.paper}", "", f"**Here.** {table.about}"]
        if table.sweep:
            sweep = ROOT / table.sweep / "sweep.json"
            if _present(sweep):
                planned = sum(len(c["runs"]) for c in _load(sweep)["configurations"])
                finished = sum(
                    1
                    for c in _load(sweep)["configurations"]
                    for r in c["runs"]
                    if _present(ROOT / table.sweep / "runs" / r["name"] / "summary.json")
                )
                lines += ["", f"Of the {planned} runs planned, {finished} have finished (rerun `python benchmarks/results.py` as more do)."]
        if table.history:
            lines += ["", f"How it was worked out: [{table.history.removesuffix('.md')}]({history}{table.history})."]
        lines += [
            "",
            "| claim | paper | ours | seeds | files | command | recorded |",
            "|---|---|---|---|---|---|---|",
        ]
        for claim in claims:
            text, found = row(claim, site)
            lines.append(text)
            if not found:
                missing.append(f"{table.title}: {claim.claim}")
        if table.plots:
            lines += [
                "",
                "Plots: "
                + "; ".join(f"`{text}`" if text.startswith(("studio ", "python ", "nice ")) else text for text in table.plots)
                + ".",
            ]
        lines.append("")
    unknown = sorted({c.table for c in CLAIMS} - {t.anchor for t in TABLES})
    if unknown:
        raise ValueError(f"claims name tables that do not exist: {unknown}")
    lines += ["## Claims with no recorded summary yet", ""] + [f"- {text}" for text in missing] + [""]
    return "\n".join(lines)


def write(out: Path) -> list[Path]:
    written = []
    for name, site in zip(PAGES, (False, True)):
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(page(site))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT, help="write OUT/RESULTS.md and OUT/docs/results.md")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if either page is not what this would write")
    args = parser.parse_args(argv)
    if args.check:
        stale = [name for name, site in zip(PAGES, (False, True)) if not (ROOT / name).is_file() or (ROOT / name).read_text() != page(site)]
        for name in stale:
            print(f"{name} is out of date: run python benchmarks/results.py", file=sys.stderr)
        return 1 if stale else 0
    for path in write(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
