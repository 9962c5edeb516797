"""Where the control loop's late steps come from: the OS (a core for the woken thread) or the GIL.

    python benchmarks/diagnostics/loop_wakeup.py [--seconds 40] [--unprivileged] [--server-arg=--loop-priority=normal] [--no-record]

Runs benchmarks/realtime.py (the page open in headless Chromium, a key held 0.5 s every 2 s) with
the server's control loop instrumented by benchmarks/diagnostics/loop_wakeup/ (see its sitecustomize.py):
each sleep ends in C, which reads the clock before Python takes the GIL back. Prints, per step,
the percentiles of the period, the tick, the OS's part and the GIL's part of the lateness, and
appends a row to benchmarks/results/records.md. Needs a C compiler (cc) to build the helper; Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = ROOT / "benchmarks" / "diagnostics" / "loop_wakeup"
sys.path.insert(0, str(ROOT / "benchmarks"))

from record import append_row, machine  # noqa: E402


def split(rows: list) -> dict:
    """Percentiles (p50, p90, p99, max) in ms of the period, the tick and the two parts of the lateness."""
    data = np.array(rows, dtype=np.float64)
    parts = {"period": np.diff(data[:, 0]), "tick": data[:, 1], "os_late": data[:, 2], "gil_wait": data[:, 3]}
    return {name: [float(np.percentile(v * 1000.0, q)) for q in (50, 90, 99, 100)] for name, v in parts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="the measured teaching session")
    parser.add_argument("--unprivileged", action="store_true", help="as realtime.py: without CAP_SYS_NICE")
    parser.add_argument("--server-arg", action="append", default=[], metavar="ARG", help="as realtime.py")
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        parser.error("needs a C compiler (cc) to build the wake-up helper")
    work = Path(tempfile.mkdtemp(prefix="studio-loop-wakeup-"))
    library, out = work / "libwake.so", work / "rows.json"
    subprocess.run([compiler, "-O2", "-shared", "-fPIC", "-o", str(library), str(HERE / "wake.c")], check=True)
    env = dict(
        os.environ,
        LOOP_WAKEUP_LIB=str(library),
        LOOP_WAKEUP_OUT=str(out),
        PYTHONPATH=os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")])),
    )
    command = [
        sys.executable,
        str(ROOT / "benchmarks" / "realtime.py"),
        "--seconds",
        str(args.seconds),
        "--memory-seconds",
        str(args.seconds),
        "--floor-seconds",
        "10",
        "--json",
        "--no-record",
        *(["--unprivileged"] if args.unprivileged else []),
        *(f"--server-arg={a}" for a in args.server_arg),
    ]
    result = json.loads(subprocess.run(command, env=env, check=True, capture_output=True, text=True).stdout)
    figures = split(json.loads(out.read_text()))
    text = (
        f"control loop {result['loop_priority']}{' (unprivileged run)' if args.unprivileged else ''}, "
        f"{len(json.loads(out.read_text()))} steps; p50/p90/p99/max ms: "
        + "; ".join(f"{name} {'/'.join(f'{v:.2f}' for v in values)}" for name, values in figures.items())
        + f"; realtime.py's period p99 {result['period_p99_ms']:.1f} against a floor of {result['floor_p99_ms']:.1f}"
    )
    print(text)
    if not args.no_record:
        line = "python benchmarks/diagnostics/loop_wakeup.py " + " ".join(sys.argv[1:])
        append_row(
            "The control loop's late steps: the OS or the GIL (`benchmarks/diagnostics/loop_wakeup.py`)",
            ["date", "command", "machine", "figures"],
            [f"{datetime.now(UTC):%Y-%m-%d}", f"`{line.strip()}`", machine(), text],
        )


if __name__ == "__main__":
    main()
