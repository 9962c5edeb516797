"""Append a row to one table of benchmarks/results/records.md (each benchmark keeps its own section).

The rows are a log of what the scripts measured, with command, date and machine. The results that
hold today are RESULTS.md, which benchmarks/results.py writes from the recorded summaries; the rows
recorded before 2026-12-25 are in git: `git show 2ca4843:BENCHMARKS.md`.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

RECORDS = Path(__file__).resolve().parent / "results" / "records.md"
TITLE = "# Benchmark records\n\nRows appended by the benchmark scripts (benchmarks/record.py). The results are in RESULTS.md.\n"


def append_row(section: str, header: list[str], cells: list[str]) -> None:
    """Add ``cells`` as the last row of the table under ``## section``, creating both if missing."""
    text = RECORDS.read_text() if RECORDS.exists() else TITLE
    lines = text.rstrip("\n").split("\n")
    row = "| " + " | ".join(cell.replace("|", "/").replace("\n", " ") for cell in cells) + " |"
    heading = f"## {section}"
    if heading not in lines:
        lines += ["", heading, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header), row]
    else:
        start = lines.index(heading)
        end = start + 1
        while end < len(lines) and not lines[end].startswith("## "):
            end += 1
        last_row = (
            max(i for i in range(start, end) if lines[i].startswith("|"))
            if any(lines[i].startswith("|") for i in range(start, end))
            else None
        )
        if last_row is None:
            lines[end:end] = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), row]
        else:
            lines.insert(last_row + 1, row)
    RECORDS.parent.mkdir(parents=True, exist_ok=True)
    RECORDS.write_text("\n".join(lines) + "\n")


def cpu_name() -> str:
    """The CPU's model name (Linux), e.g. "AMD EPYC"; rows from different CPUs are not comparable."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def machine() -> str:
    """The machine column of a row: architecture, CPU model and core count."""
    return f"{platform.machine()} {cpu_name()}, {os.cpu_count()} cores"
