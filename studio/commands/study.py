"""`studio study` and its actions: init, show, status, withdraw (the study itself is studio/study/)."""

from __future__ import annotations

import dataclasses
import json

from studio.commands.common import add_sessions_flag, add_studies_flag
from studio.core import flags
from studio.core.config import ARCHS
from studio.core.errors import StudioError
from studio.study.config import StudyPlan

STUDY_INIT = flags.FlagGroup(
    StudyPlan,
    (
        flags.Flag("participants"),
        flags.Flag("conditions"),
        flags.Flag("env"),
        flags.Flag("time_limit_s", "--time-limit"),
        flags.Flag("practice_s", "--practice"),
        flags.Flag("episode_seconds"),
        flags.Flag("arch", choices=ARCHS),
        flags.Flag("hz"),
        flags.Flag("seed"),
        flags.Flag("credit_steps"),
        flags.Flag("reaction_steps"),
        flags.Flag("press_reaction"),
        flags.Flag("seed_per_participant"),
    ),
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "study",
        help="set up and run a user study: participants, counterbalanced conditions, progress, withdrawals",
        description=(
            "Set up, follow and manage user studies. Each study is a folder under --studies with its study.json, "
            "its participants' progress (participants/), who withdrew (withdrawals.json) and pilot runs (pilot/)."
        ),
    )
    actions = p.add_subparsers(dest="action")
    actions.required = True
    init = actions.add_parser(
        "init",
        help="write a new study file",
        description=(
            "Write studies/NAME/study.json: pseudonymous participant ids P01..PNN, a counterbalanced order of "
            "the conditions for each (AB/BA alternating; a balanced Latin square for more), the consent text and "
            "its version, the form fields, the NASA-TLX scales, and the settings every session is pinned to "
            "(arch, precision, hz, world-model rate, feature refresh, policy share; a seed per participant): "
            "`serve --study` takes them from the file and refuses flags that say otherwise. Edit it by hand "
            "if you like (before anyone takes part): every load checks it."
        ),
        formatter_class=flags.HelpFormatter,
    )
    init.add_argument("name", help="the study's name (1-64 of A-Z a-z 0-9 _ -)")
    flags.add_group(init, STUDY_INIT)
    add_studies_flag(init)
    init.set_defaults(run=run_init)
    show = actions.add_parser(
        "show", help="check a study file; print its settings, orders and the time per participant", formatter_class=flags.HelpFormatter
    )
    show.add_argument("name")
    add_studies_flag(show)
    show.set_defaults(run=run_show)
    status = actions.add_parser(
        "status",
        help="each participant's phase, sessions, minutes taught and answers",
        description=(
            "A table of the study's participants: the phase each reached (or not started, or withdrawn), the "
            "sessions recorded, the minutes taught in them, and how many answers are in (naming the missing). "
            "Pilot runs are left out; --pilot shows them instead."
        ),
        formatter_class=flags.HelpFormatter,
    )
    status.add_argument("name")
    add_studies_flag(status)
    add_sessions_flag(status)
    status.add_argument("--pilot", action="store_true", help="show the pilot runs (studies/NAME/pilot) instead")
    status.set_defaults(run=run_status)
    withdraw = actions.add_parser(
        "withdraw",
        help="delete a participant's sessions and answers on their request; keep only who and when",
        description=(
            "Delete PARTICIPANT's progress file (consent, form, NASA-TLX and preference answers) and every session "
            "recorded for them in this study, after a y/N confirmation. studies/NAME/withdrawals.json keeps the "
            "pseudonymous id and the time, no data; status and the report show the withdrawal, and serve refuses "
            "the id afterwards. Reports written before still hold the data: write them again."
        ),
        formatter_class=flags.HelpFormatter,
    )
    withdraw.add_argument("name")
    withdraw.add_argument("participant", metavar="PARTICIPANT", help="the pseudonymous id, e.g. P03")
    withdraw.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    add_studies_flag(withdraw)
    add_sessions_flag(withdraw)
    withdraw.set_defaults(run=run_withdraw)


def run_init(args) -> int:
    from studio.study.config import new_study, write_study

    study = new_study(args.name, flags.build(args, STUDY_INIT))
    path = write_study(args.studies, study)
    print(
        f"wrote {path}: {len(study.participants)} participants, conditions {', '.join(study.conditions)}, "
        f"{study.time_limit_s:g} s each after {study.practice_s:g} s of practice, on {study.env}; pinned: "
        f"{_pins(study)}"
    )
    return 0


def _pins(study) -> str:
    s = study.settings
    seeds = sorted(set(study.seeds.values()))
    return (
        f"arch {s.arch}, precision {s.precision}, {s.hz:g} Hz, {study.episode_steps}-step episodes, "
        f"world model {'the learner budget' if s.wm_updates_per_step is None else f'{s.wm_updates_per_step:g} iterations/step'}, "
        f"feature refresh {s.feature_refresh}, policy share {s.policy_share:g}, "
        + (f"seed {seeds[0]} for everyone" if len(seeds) == 1 else "a seed per participant")
    )


def run_show(args) -> int:
    from studio.study.config import STUDY_VERSION, load_study
    from studio.study.estimate import format_estimate

    study = load_study(args.studies, args.name)
    print(
        f"study {study.name}: {study.env}, conditions {', '.join(study.conditions)}, {study.time_limit_s:g} s each, "
        f"{study.practice_s:g} s practice, {study.episode_seconds:g} s episodes, consent version {study.consent_version}"
    )
    print(f"pinned: {_pins(study)}")
    if study.version < STUDY_VERSION:
        print(
            f"  (a version-{study.version} file: it pins nothing itself, so it runs with the values above, serve's defaults "
            f'when it was written; to pin others, set "version": {STUDY_VERSION}, add "settings": '
            + json.dumps(dataclasses.asdict(study.settings))
            + ' and a "seed" to each participant)'
        )
    for participant, order in study.participants.items():
        print(f"  {participant}  {' -> '.join(order)}  seed {study.seed(participant)}")
    print(format_estimate(study))
    return 0


def run_status(args) -> int:
    from studio.study.config import load_study, pilot_sessions
    from studio.study.protocol import progress_path
    from studio.study.status import format_status, study_status

    study = load_study(args.studies, args.name)
    sessions = pilot_sessions(args.studies, study.name) if args.pilot else args.sessions
    rows = study_status(study, args.studies, sessions, pilot=args.pilot)
    pilot_runs = sum(progress_path(args.studies, study, pid, pilot=True).exists() for pid in study.participants)
    print(format_status(study, rows, pilot=args.pilot, pilot_runs=pilot_runs))
    return 0


def run_withdraw(args) -> int:
    from studio.study.config import check_participant_id, load_study
    from studio.study.withdraw import plan_withdrawal, withdraw

    check_participant_id(args.participant)  # before anything else: the id is never made into a path unchecked
    study = load_study(args.studies, args.name)
    plan = plan_withdrawal(study, args.studies, args.sessions, args.participant)
    if plan.empty:
        if plan.withdrawn_before is not None:
            print(f"{args.participant} withdrew already ({plan.withdrawn_before.get('withdrawn_at_utc', '')}); nothing is left to delete")
            return 0
        raise StudioError(
            f"{args.participant} has no progress file and no sessions in {args.sessions}: nothing to withdraw "
            "(a withdrawal is only recorded with the data it deletes)"
        )
    print(f"withdrawing {args.participant} from study {study.name} deletes, for good:")
    print("\n".join(plan.describe()))
    if plan.unreadable:
        print(
            f"  (not deleted: {len(plan.unreadable)} session folder(s) whose session.json cannot be read, so whose they are "
            f"cannot be told: {', '.join(str(f) for f in plan.unreadable)}; check them by hand)"
        )
    if not args.yes:
        try:
            answer = input("Delete these for good? [y/N] ")
        except EOFError:
            answer = ""
        if answer.strip().lower() not in ("y", "yes"):
            print("nothing was deleted")
            return 1
    record = withdraw(plan, study, args.studies)
    print(
        f"deleted {len(plan.sessions)} session(s) and the answers of {args.participant}; withdrawals.json records the "
        f"withdrawal ({record['withdrawn_at_utc']}). Reports written before still hold their data: write them again."
    )
    return 0
