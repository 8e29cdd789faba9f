"""Each benchmark's section of docs/benchmarks.md, written by the script that measured it.

A section is `## <heading>`, then one paragraph naming the machine and the date, then the script's
tables, then the notes people wrote about the run. `write_section` replaces the machine paragraph and
the tables and keeps the notes byte for byte, so a rerun refreshes the figures without losing what was
said about them; a heading the file does not have yet becomes a new section at its end. Scripts write
only when asked (`--write-docs`), so a quick run never rewrites the docs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "benchmarks.md"

Table = Sequence[str]  # the lines of one markdown table


def add_docs_arguments(parser: argparse.ArgumentParser) -> None:
    """`--write-docs` (off by default) and `--docs PATH`, the same in every benchmark."""
    parser.add_argument("--write-docs", action="store_true",
                        help="replace this benchmark's machine line and table in --docs (its notes are kept)")
    parser.add_argument("--docs", type=Path, default=DOCS, help="the markdown file --write-docs writes")


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]], align: str = "") -> list[str]:
    """The lines of a markdown table; `align` has a letter per column, "l" or "r" (left when missing)."""
    separator = "|" + "".join("---:|" if align[i:i + 1] == "r" else "---|" for i in range(len(header)))
    return ["| " + " | ".join(header) + " |", separator, *("| " + " | ".join(cells) + " |" for cells in rows)]


def aligned(cells: Sequence[str], widths: Sequence[str]) -> str:
    """One line of a plain-text table: each cell formatted to its width ("<14", ">8"), a space apart."""
    return " ".join(f"{cell:{width}}" for cell, width in zip(cells, widths, strict=True))


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, or "unknown CPU" where there is none."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "cpu model") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return "unknown CPU"


def vector_extensions() -> str:
    """The CPU's vector extensions that decide what its cores can compute per cycle, e.g. 'avx2 fma'."""
    wanted = ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")
    try:
        with open("/proc/cpuinfo") as info:
            flags = next((line.split(":", 1)[1].split() for line in info if line.startswith("flags")), [])
    except OSError:
        return "unknown vector extensions"
    return " ".join(flag for flag in wanted if flag in flags) or "no AVX2"


def machine_line(context: str = "") -> str:
    """CPUs, their model and vector extensions, torch's version when this process has imported torch,
    `context`, today's date."""
    parts = [f"{os.cpu_count()} CPUs ({cpu_model()}, {vector_extensions()})"]
    torch = sys.modules.get("torch")
    if torch is not None:
        parts.append(f"torch {torch.__version__}")
    machine = ", ".join(parts)
    return "; ".join(filter(None, (machine, context, time.strftime("%Y-%m-%d")))) + "."


def _is_table(line: str) -> bool:
    return line.startswith("|")


def _is_blank(line: str) -> bool:
    return not line.strip()


def _section_block(heading: str, machine: str, tables: Sequence[Table]) -> list[str]:
    block = [f"## {heading}\n", "\n", machine + "\n"]
    for table in tables:
        block += ["\n", *(line + "\n" for line in table)]
    return block


def replace_section(text: str, heading: str, machine: str, tables: Sequence[Table]) -> str:
    """`text` with section `heading`'s machine paragraph and tables replaced, or the section appended.

    The machine paragraph is the section's first paragraph unless that is a table; the tables are the
    ones that follow it, up to the first paragraph that is not a table, where the notes begin.
    """
    lines = text.splitlines(keepends=True)
    title = f"## {heading}"
    start = next((i for i, line in enumerate(lines) if line.rstrip("\r\n") == title), None)
    block = _section_block(heading, machine, tables)
    if start is None:
        head = text.rstrip("\n")
        return (head + "\n\n" if head else "") + "".join(block)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))

    i = start + 1
    while i < end and _is_blank(lines[i]):
        i += 1
    while i < end and not _is_blank(lines[i]) and not _is_table(lines[i]):
        i += 1  # the machine paragraph
    notes = i
    while True:  # the tables: each after blank lines, until something that is not a table
        j = notes
        while j < end and _is_blank(lines[j]):
            j += 1
        if j == end or not _is_table(lines[j]):
            break
        while j < end and _is_table(lines[j]):
            j += 1
        notes = j

    rest = lines[notes:end]
    if not rest and end < len(lines):
        rest = ["\n"]  # the blank line before the next section
    return "".join(lines[:start] + block + rest + lines[end:])


def write_section(heading: str, tables: Sequence[Table], context: str = "", docs: Path = DOCS) -> None:
    """Write section `heading` of `docs` (see `replace_section`) with this machine's line and `tables`."""
    text = docs.read_text() if docs.exists() else ""
    docs.write_text(replace_section(text, heading, machine_line(context), tables))
    shown = docs.resolve()
    print(f"wrote {shown.relative_to(ROOT) if shown.is_relative_to(ROOT) else docs} (section {heading})")
