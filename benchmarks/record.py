"""Append a row to one table of BENCHMARKS.md (each benchmark keeps its own section)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"


def append_row(section: str, header: list[str], cells: list[str]) -> None:
    """Add ``cells`` as the last row of the table under ``## section``, creating both if missing."""
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else "# Benchmarks\n"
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
        last_row = max(i for i in range(start, end) if lines[i].startswith("|")) if any(
            lines[i].startswith("|") for i in range(start, end)) else None
        if last_row is None:
            lines[end:end] = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), row]
        else:
            lines.insert(last_row + 1, row)
    BENCHMARKS.write_text("\n".join(lines) + "\n")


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
