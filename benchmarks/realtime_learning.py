"""Teaching in real time, the closest a script comes to a person: `studio serve` at 20 Hz with the
page open in headless Chromium, `studio teach` (the simulated teacher) correcting it over the
teacher API, then the learned policy evaluated alone on `studio simulate`'s evaluation seeds.

    python benchmarks/realtime_learning.py [--steps 7000] [--env pendulum] [--method dcoach] [--seed 0]
                                           [--out DIR] [--no-browser] [--no-simulate] [--no-record]
                                           [--server-arg=--flag=value ...] [--learner-costs FILE]

After --steps steps the teacher is stopped and the server gets SIGTERM; the time it takes to end is
measured and every step must be in its session folder. The policy of the session's last
checkpoint (written at that stop) is evaluated with `studio simulate`'s evaluation code, and
normalised by the same oracle and random returns. Unless --no-simulate, `studio simulate` runs the
same env, method, seed and steps at its default (calibrated) learner budget for comparison, with
`--delay 1`: in real time the teacher's answer to step N arrives after that step has been decided
and applies to step N+1, which is what simulate's one-step reaction delay models.

Writes DIR/summary.json with simulate's fields (env, method, arch, seeds, steps, oracle_return,
random_return, curve, final_normalized_mean, final_return_mean, feedback_steps_mean,
wm_updates_per_step) and the real-time figures (policy updates per step, shutdown seconds,
steps recorded, the simulate run's final figure), and appends a row to benchmarks/results/records.md.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from datetime import UTC, datetime
from pathlib import Path

from studio.core.methods import PERSON_METHODS

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))


def status(api_port: int) -> dict | None:
    try:
        return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/status", timeout=5).read())
    except OSError:
        return None


def start_serve(args, out: Path, sessions: Path, port: int, api_port: int) -> subprocess.Popen:
    """`studio serve` for a benchmark's session (``args``: env, method, seed, server_arg), with the true
    state for teachers; its log, where it prints the page's address, in OUT/serve.log."""
    command = [str(Path(sys.executable).parent / "studio"), "serve", "--env", args.env, "--method", args.method,
               "--seed", str(args.seed), "--port", str(port), "--api-port", str(api_port), "--sessions", str(sessions),
               "--allow-scripted-teacher", *args.server_arg]  # fmt: skip
    return subprocess.Popen(command, cwd=ROOT, stdout=open(out / "serve.log", "w"), stderr=subprocess.STDOUT)


def evaluation_fields(evaluation: dict, step_count: int) -> dict:
    """summary.json's fields, as simulate writes them, from ``evaluate_checkpoint``'s result after
    ``step_count`` real-time steps (one point on the curve, the final one)."""
    point = {"step": step_count, "return_mean": evaluation["return_mean"], "return_min": min(evaluation["returns"]),
             "return_max": max(evaluation["returns"]), "normalized_mean": evaluation["normalized"],
             "normalized_min": evaluation["normalized"], "normalized_max": evaluation["normalized"]}  # fmt: skip
    return {
        "oracle_return": evaluation["oracle_return"],
        "random_return": evaluation["random_return"],
        "curve": [point],
        "final_normalized_mean": evaluation["normalized"],
        "final_return_mean": evaluation["return_mean"],
        "eval_returns": evaluation["returns"],
        "feedback_steps_mean": evaluation["feedback_steps"],
        "wm_updates_per_step": evaluation["wm_iterations"] / step_count,
        "policy_updates_per_step": evaluation["policy_updates"] / step_count,
        "checkpoint_step": evaluation["checkpoint_step"],
    }


EPISODE_WINDOW = 10  # training episodes per point of the session's own curve


def episode_windows(folder: Path, oracle_return: float, random_return: float) -> list[dict]:
    """The session's training episodes (episodes.csv) in windows of EPISODE_WINDOW: each window's last
    step, mean return, normalised as simulate normalises, and corrected steps. A long session's own
    curve: where it was best, and whether it stayed there once the teacher went quiet."""
    from studio.sessions.catalog import read_episode_rows

    rows = [r for r in read_episode_rows(folder) if r["eval"] == 0]
    span = oracle_return - random_return if abs(oracle_return - random_return) > 1e-9 else 1.0
    windows = []
    for start in range(0, len(rows) - EPISODE_WINDOW + 1, EPISODE_WINDOW):
        part = rows[start : start + EPISODE_WINDOW]
        mean = sum(r["return"] for r in part) / len(part)
        windows.append(
            {
                "episodes": f"{part[0]['episode']}-{part[-1]['episode']}",
                "last_step": part[-1]["first_step"] + part[-1]["length"] - 1,
                "return_mean": mean,
                "normalized": (mean - random_return) / span,
                "feedback_steps": sum(r["feedback_steps"] for r in part),
            }
        )
    return windows


def evaluate_checkpoint(folder: Path, env: str, method: str, eval_episodes: int) -> dict:
    """The final policy of a recorded session on simulate's evaluation seeds, normalised as simulate does."""
    from studio.core.config import SimulateConfig
    from studio.envs import make_env
    from studio.model import files as checkpoint
    from studio.results.curves import normalize
    from studio.runtime.evaluation import evaluate_policy, reference_returns

    latest = checkpoint.latest(folder / "checkpoints")
    if latest is None:
        raise SystemExit(f"{folder} holds no checkpoint to evaluate")
    state = checkpoint.load(latest)
    network = state["network"]
    config = SimulateConfig(env=env, method=method, seeds=(0,), eval_episodes=eval_episodes, model=network.config)
    eval_env = make_env(env)
    returns = evaluate_policy(network, eval_env, eval_episodes, config)
    eval_env.close()
    references = reference_returns(config)
    mean = float(sum(returns) / len(returns))
    return {
        "returns": returns,
        "return_mean": mean,
        "normalized": normalize(mean, references),
        **references,
        "wm_iterations": state["trainer"].iterations,
        "policy_updates": state["learner"].updates,
        "feedback_steps": state["learner"].feedback_steps,
        "checkpoint_step": state["handled_step"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=7000, help="control steps to teach (7000 = 5 min 50 s at 20 Hz)")
    parser.add_argument("--env", default="pendulum")
    parser.add_argument("--method", default="dcoach", choices=PERSON_METHODS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: a new temporary folder)")
    parser.add_argument("--no-browser", action="store_true", help="no Chromium page (the server still runs its UI)")
    parser.add_argument("--no-simulate", action="store_true", help="skip the studio simulate comparison")
    parser.add_argument("--no-record", action="store_true", help="do not append a row to benchmarks/results/records.md")
    parser.add_argument(
        "--server-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="appended to the `studio serve` command line (repeatable; write --server-arg=--flag=value)",
    )
    parser.add_argument(
        "--learner-costs",
        type=Path,
        default=None,
        metavar="FILE",
        help="the simulate comparison spends this machine's learner budget (a `benchmarks/realtime.py "
        "--write-costs` file) instead of the built-in table's",
    )
    parser.add_argument(
        "--write-costs",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the learner cost table this teaching run measured (as `realtime.py --write-costs` does, "
        "from the learner's own timers); without --learner-costs the simulate comparison spends it",
    )
    args = parser.parse_args()
    if args.steps < 50:
        parser.error("--steps must be >= 50")
    out = args.out or Path(tempfile.mkdtemp(prefix="studio-rtlearn-"))
    out.mkdir(parents=True, exist_ok=True)
    sessions = out / "sessions"

    from helpers import CHROMIUM, CHROMIUM_FLAGS, free_port, served_page

    from studio.sessions.catalog import read_metadata
    from studio.sessions.folder import read_columns

    bin_dir = Path(sys.executable).parent
    port, api_port = free_port(), free_port()
    server = start_serve(args, out, sessions, port, api_port)
    teacher = None
    playwright = context = None
    try:
        deadline = time.monotonic() + 120
        while (first := status(api_port)) is None:
            if server.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"studio serve did not start: see {out / 'serve.log'}")
            time.sleep(0.5)
        if not args.no_browser:
            from playwright.sync_api import sync_playwright

            playwright = sync_playwright().start()
            context = playwright.chromium.launch_persistent_context(
                tempfile.mkdtemp(), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000}
            )
            page = context.new_page()
            page_url = served_page(out / "serve.log")
            if page_url is None:
                raise SystemExit(f"studio serve printed no page address: see {out / 'serve.log'}")
            page.goto(page_url)
            page.wait_for_function("window.__studio && window.__studio.connected", timeout=60_000)
        teacher = subprocess.Popen(
            [str(bin_dir / "studio"), "teach", "--url", f"http://127.0.0.1:{api_port}", "--quiet"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        started, last_print = time.monotonic(), 0.0
        while True:
            now = status(api_port) or {}
            step = now.get("step", 0)
            if time.monotonic() - last_print > 30:
                last_print = time.monotonic()
                learner = now.get("learner") or {}
                print(
                    f"step {step}/{args.steps}, world model {learner.get('wm_iterations')}, policy updates "
                    f"{learner.get('policy_updates')}, backlog {learner.get('backlog_steps')}",
                    file=sys.stderr,
                    flush=True,
                )
            if step >= args.steps:
                break
            if server.poll() is not None or teacher.poll() is not None:
                raise SystemExit(f"the server or the teacher ended early:\n{teacher.stderr.read() if teacher.poll() is not None else ''}")
            if context is not None:
                page.wait_for_timeout(500)  # keeps the driver's queue drained
            else:
                time.sleep(0.5)
        taught_seconds = time.monotonic() - started
        before_stop = status(api_port) or {}
    finally:
        if teacher is not None and teacher.poll() is None:
            teacher.send_signal(signal.SIGTERM)
            teacher.wait(timeout=30)
        if context is not None:
            context.close()
            playwright.stop()
        stop_started = time.monotonic()
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=120)
            except subprocess.TimeoutExpired:
                server.kill()
        shutdown_seconds = time.monotonic() - stop_started
    folder = sessions / first["session"]
    recorded = read_columns(folder, ("step", "eval"))
    metadata = read_metadata(folder)
    steps_recorded = int(recorded["step"].max()) if len(recorded["step"]) else 0
    evaluation = evaluate_checkpoint(folder, args.env, args.method, args.eval_episodes)
    step_count = max(1, before_stop.get("step", args.steps))
    learner = before_stop.get("learner") or {}
    # the learner's time split over the taught steps, from its own timers (as realtime.py reports it)
    from realtime import LEARNER_PARTS, difference, dig

    spent = {
        part: difference(dig(before_stop, "learner", "seconds", part), dig(first, "learner", "seconds", part)) or 0.0
        for part in LEARNER_PARTS
    }
    total = sum(spent.values())
    learner_split = {part: seconds / total for part, seconds in spent.items()} if total > 0 else None
    summary = {
        "env": args.env,
        "method": args.method,
        "arch": "full",
        "seeds": [args.seed],
        "steps": step_count,
        **evaluation_fields(evaluation, step_count),
        "dropped_replays": learner.get("dropped_replays"),
        "learner_split": learner_split,
        "features_computed_per_step": (learner.get("features_computed") or 0) / step_count,
        "taught_seconds": taught_seconds,
        "shutdown_seconds": shutdown_seconds,
        "steps_recorded": steps_recorded,
        "steps_at_stop": before_stop.get("step"),
        "session_status": metadata.get("status"),
        "browser": not args.no_browser,
        "session": str(folder),
    }
    windows = episode_windows(folder, evaluation["oracle_return"], evaluation["random_return"])
    if windows:
        summary["episode_windows"] = windows
        summary["best_window_normalized"] = max(w["normalized"] for w in windows)
        summary["last_window_normalized"] = windows[-1]["normalized"]
    if args.write_costs is not None:
        from realtime import timed_costs, write_costs

        def per_step(key):
            return (difference(dig(before_stop, "learner", key), dig(first, "learner", key)) or 0) / step_count

        update_ms, row_ms = timed_costs(first, before_stop)
        write_costs(
            args.write_costs,
            learner_split or {},
            wm_per_step=per_step("wm_iterations"),
            updates_per_step=per_step("policy_updates"),
            rows_per_step=per_step("features_computed"),
            update_ms=update_ms,
            row_ms=row_ms,
            log=sys.stderr,
            command="python benchmarks/realtime_learning.py " + " ".join(sys.argv[1:]),
        )
        if args.learner_costs is None:
            args.learner_costs = args.write_costs
    if not args.no_simulate:
        sim_out = out / "simulate"
        subprocess.run(
            [
                str(bin_dir / "studio"),
                "simulate",
                "--env",
                args.env,
                "--method",
                args.method,
                "--steps",
                str(step_count),
                "--seeds",
                "1",
                "--first-seed",
                str(args.seed),
                "--eval-every",
                str(step_count),
                "--eval-episodes",
                str(args.eval_episodes),
                "--delay",
                "1",
                "--out",
                str(sim_out),
                "--quiet",
                *(["--learner-costs", str(args.learner_costs.resolve())] if args.learner_costs else []),
            ],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
        )
        simulated = json.loads((sim_out / "summary.json").read_text())
        summary["simulate"] = {
            k: simulated[k] for k in ("final_normalized_mean", "final_return_mean", "feedback_steps_mean", "wm_updates_per_step")
        }
        summary["simulate"]["learner_costs"] = str(args.learner_costs) if args.learner_costs else "built-in"
        summary["simulate_gap"] = evaluation["normalized"] - simulated["final_normalized_mean"]
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = (
        f"{step_count} real-time steps ({taught_seconds:.0f} s, page {'open' if not args.no_browser else 'closed'}): "
        f"normalised {evaluation['normalized']:.3f} (returns {', '.join(f'{r:.0f}' for r in evaluation['returns'])}); "
        f"world model {summary['wm_updates_per_step']:.3f} it/step, policy {summary['policy_updates_per_step']:.2f} updates/step, "
        f"{evaluation['feedback_steps']} corrected steps"
        + (
            "; learner time world model/policy/publish/idle "
            + "/".join(f"{100 * learner_split[part]:.0f}" for part in learner_split)
            + " %"
            if learner_split
            else ""
        )
        + f"; SIGTERM -> exit {shutdown_seconds:.1f} s, "
        f"{steps_recorded} steps recorded of {before_stop.get('step')}, status {metadata.get('status')}"
    )
    if "simulate" in summary:
        text += (
            f"; studio simulate, same seed and steps ({summary['simulate']['learner_costs']} learner costs): "
            f"{summary['simulate']['final_normalized_mean']:.3f} "
            f"(world model {summary['simulate']['wm_updates_per_step']:.3f} it/step), gap {summary['simulate_gap']:+.3f}"
        )
    print(json.dumps(summary, indent=2))
    print(text, file=sys.stderr)
    if not args.no_record:
        from record import append_row, machine

        command = "python benchmarks/realtime_learning.py " + " ".join(a for a in sys.argv[1:])
        append_row(
            "Teaching in real time (`benchmarks/realtime_learning.py`)",
            ["date", "command", "machine", "figures"],
            [f"{datetime.now(UTC):%Y-%m-%d}", f"`{command.strip()}`", f"{machine()}, {args.env}/{args.method}, seed {args.seed}", text],
        )


if __name__ == "__main__":
    main()
