"""bench/report.py: a benchmark rewrites its own section of docs/benchmarks.md and nothing else."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "benchmarks.md"

_spec = importlib.util.spec_from_file_location("bench_report", ROOT / "bench" / "report.py")
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)

TABLE = ["| what | ms |", "|---|---:|", "| something new | 1.5 |"]
SECOND_TABLE = ["| target | met |", "|---|---|", "| fast enough | yes |"]


def split_sections(text: str) -> tuple[str, dict[str, str]]:
    """The text before the first section, and each section's text by its heading (without "## ")."""
    parts = re.split(r"(?m)^(?=## )", text)
    sections = {}
    for part in parts[1:]:
        sections[part.splitlines()[0][3:]] = part
    return parts[0], sections


def notes_of(section: str) -> str:
    """What follows the section's tables (each after blank lines, from the first one on): the notes people wrote."""
    lines = section.splitlines(keepends=True)
    end = next(i for i, line in enumerate(lines) if line.startswith("|"))
    while True:
        while end < len(lines) and lines[end].startswith("|"):
            end += 1
        after = end
        while after < len(lines) and not lines[after].strip():
            after += 1
        if after == len(lines) or not lines[after].startswith("|"):
            return "".join(lines[end:])
        end = after


@pytest.fixture
def docs(tmp_path) -> Path:
    copy = tmp_path / "benchmarks.md"
    shutil.copyfile(DOCS, copy)
    return copy


HEADINGS = list(split_sections(DOCS.read_text())[1])


def test_the_docs_have_the_sections_the_scripts_write():
    for script in ("model", "server", "threads", "decode", "ui", "inspect_recording"):
        assert any(heading.endswith(f"`bench/{script}.py`") for heading in HEADINGS), script


@pytest.mark.parametrize("heading", HEADINGS)
def test_a_section_gets_the_new_machine_line_and_table_and_keeps_its_notes(docs, heading):
    before_preamble, before = split_sections(docs.read_text())
    report.write_section(heading, [TABLE], "a context", docs)
    preamble, after = split_sections(docs.read_text())

    assert preamble == before_preamble
    assert list(after) == list(before)  # no section lost, added or moved
    for other in before:
        if other != heading:
            assert after[other] == before[other], other
    assert notes_of(after[heading]) == notes_of(before[heading])

    lines = after[heading].splitlines()
    machine = lines[2]
    assert lines[:2] == [f"## {heading}", ""]
    assert machine == report.machine_line("a context")
    assert lines[3:4 + len(TABLE)] == ["", *TABLE]
    old_table = [line for line in before[heading].splitlines() if line.startswith("|")]
    assert not set(old_table) & set(lines)
    old_machine = before[heading].split("\n\n")[1]
    assert old_machine not in after[heading]


def test_writing_twice_changes_nothing_more(docs):
    heading = HEADINGS[1]
    report.write_section(heading, [TABLE, SECOND_TABLE], "two tables", docs)
    once = docs.read_bytes()
    report.write_section(heading, [TABLE, SECOND_TABLE], "two tables", docs)
    assert docs.read_bytes() == once


def test_two_tables_then_one_keeps_the_notes(docs):
    heading = HEADINGS[1]
    notes = notes_of(split_sections(docs.read_text())[1][heading])
    report.write_section(heading, [TABLE, SECOND_TABLE], "two tables", docs)
    section = split_sections(docs.read_text())[1][heading]
    assert "\n".join(SECOND_TABLE) in section
    assert section.endswith(notes)
    report.write_section(heading, [TABLE], "one table", docs)
    section = split_sections(docs.read_text())[1][heading]
    assert "| fast enough |" not in section
    assert notes_of(section) == notes


def test_a_missing_section_is_appended(docs):
    original = docs.read_text()
    report.write_section("Something new: `bench/new.py`", [TABLE], "new", docs)
    text = docs.read_text()
    assert text.startswith(original.rstrip("\n") + "\n\n## Something new: `bench/new.py`\n")
    _, sections = split_sections(text)
    assert list(sections)[-1] == "Something new: `bench/new.py`"
    assert sections["Something new: `bench/new.py`"] == (
        f"## Something new: `bench/new.py`\n\n{report.machine_line('new')}\n\n" + "\n".join(TABLE) + "\n")
    report.write_section("Something new: `bench/new.py`", [TABLE], "new", docs)
    assert docs.read_text() == text


def test_the_machine_line_names_cpus_model_vector_extensions_torch_and_date():
    import torch

    cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
    model = next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
    flags = next(line.split(":", 1)[1].split() for line in cpuinfo if line.startswith("flags"))
    extensions = " ".join(flag for flag in ("avx2", "fma", "avx512f", "avx512_vnni") if flag in flags)
    line = report.machine_line("batch 1")
    assert line.startswith(f"{os.cpu_count()} CPUs ({model}, {extensions}")
    assert f"), torch {torch.__version__}; batch 1; " in line
    assert line.endswith(f"; {time.strftime('%Y-%m-%d')}.")


def test_bench_decode_writes_the_table_it_printed(docs, cache_dir):
    original = docs.read_text()
    command = [sys.executable, str(ROOT / "bench" / "decode.py"), "--runs", "1", "--width", "800", "--height", "600",
               "--model", "demo", "--docs", str(docs)]  # the demo network: quantized in seconds
    quiet = subprocess.run(command, capture_output=True, text=True, check=True, timeout=120)
    assert "wrote" not in quiet.stdout
    assert docs.read_text() == original  # no --write-docs: the docs stay as they were

    done = subprocess.run([*command, "--write-docs"], capture_output=True, text=True, check=True, timeout=120)
    printed = [line for line in done.stdout.splitlines() if line.startswith("|")]
    heading = "Decoding large photos: `bench/decode.py`"
    assert f"wrote {docs} (section {heading})" in done.stdout
    _, sections = split_sections(docs.read_text())
    written = [line for line in sections[heading].splitlines() if line.startswith("|")]
    assert written == printed
    assert "800x600" in printed[2]
    assert "demo forward, ONNX Runtime int8" in printed[-1], "the forward pass decoding is held against"
