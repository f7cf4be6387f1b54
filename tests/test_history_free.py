"""No tracked text file tells the story of how the work went: numbered work sessions, machine paths, issue
numbers, clones lost, commits and hours of the day narrating history. Documentation says what the project
is and does; its history is git's."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().relative_to(ROOT).as_posix()

# A short commit as prose names one: 7 to 12 hex digits, with a digit and a letter among them.
_COMMIT = r"(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,12}\b"
_DATE = r"20\d\d-[01]\d-[0-3]\d\b"

PATTERNS = {
    "a numbered work session": r"\b[Ss]essions? \d+",
    "a path on the machine the work was done on": r"/work/",
    "an issue number": r"\b[Ii]ssues? #?\d+\b|(?<![\w&/])#\d{2,5}\b(?![0-9A-Za-z])",
    "something lost": r"\blost (with|since|before|when|in)\b|\b(was|were|got|been) lost\b",
    "a commit's clone or runs": rf"\b{_COMMIT}(\^|~\d+)?('s)? (clones?|session|runs)\b|\bclones? of (commit )?{_COMMIT}",
    "a commit narrating history": rf"\b([Aa]t|[Uu]ntil|[Bb]efore|[Ss]ince|[Aa]fter) commits? {_COMMIT}|\bmade (at|by) {_COMMIT}",
    "a date narrating history": rf"\b(on|since|until|before|after) {_DATE}|\({_DATE}\)",
    "an hour of the day": r"\b(at|from|until|till) ([01]?\d|2[0-3]):[0-5]\d\b|\b\d\d:\d\d(:\d\d)?\s?(-|–|to)\s?\d\d:\d\d\b",
    "who did what when": r"\b(yesterday|last week|this morning|the other engineer|[Ww]e (ran|tried|found)|I (ran|tried|found))\b",
}
COMPILED = {what: re.compile(p) for what, p in PATTERNS.items()}

# What is never read for prose: build products drawn as images or pages, the lock's pins, the results store's
# records and tables and the published provenance tables (a run's record names the commits that made it and
# carried it over: that is provenance, kept as data), and this file.
SKIPPED = re.compile(
    r"^figures/.*\.(png|pdf|html)$|^figures/.*_provenance\.csv$|^environment\.lock$|^results/.*\.(json|csv)$"
)
# Test data that must hold such strings to test what handles them (none so far).
TEST_DATA: tuple[str, ...] = ()


def tracked_text_files() -> dict[str, str]:
    """Every tracked file's text, binary ones and the skipped ones aside."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True)
    texts = {}
    for name in filter(None, listed.stdout.split("\0")):
        path = ROOT / name
        if name == HERE or name in TEST_DATA or SKIPPED.match(name) or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            texts[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts


def history_in(text: str) -> list[tuple[int, list[str], str]]:
    """(line number, what it narrates, the line) for each line of `text` that narrates the work's history."""
    hits = []
    for number, line in enumerate(text.splitlines(), 1):
        if found := [what for what, pattern in COMPILED.items() if pattern.search(line)]:
            hits.append((number, found, line.strip()))
    return hits


def test_the_patterns_catch_a_work_log_and_spare_ordinary_text():
    log = [
        "Published in session 17 from the clone",
        "git clone /work/main /work/run-46a8148",
        "the long medium run of issue 20",
        "(papermill issues #239 and #776)",
        "Five clones were lost with their machines",
        "the d1585d2 clone made walker's four parts",
        "the 332473c runs (AVX2)",
        "Until commit ce9cc6d the evaluation redrew",
        "made at 7370cd5, one thread",
        "three runs on 2026-12-15 at commits 0345c02-7a83617",
        "Measured (2026-12-17) on this VM",
        "published jaco_reach_bottom_left at 13:20",
        "(15:34-16:00, 122-131 fps)",
    ]
    assert [line for line in log if not history_in(line)] == []
    ordinary = [
        "def run(session: str, frames: int = 100_000) -> None:",
        "proc = subprocess.Popen(cmd, start_new_session=True)  # a session of its own",
        'color = "#1f77b4"; edge = "#000000"',
        "x = table[10:20]; y = a[1:10]",
        "the digest 87c748ea7f03c313 of its snapshot",
        '"code changed since 96a8b4d608: replay; make re-runs it"',
        "finished 2027-01-02 10:00, 54.2 fps",
        "a fresh clone draws every figure from the store",
        "https://github.com/nteract/papermill/issues/239",
    ]
    assert [line for line in ordinary if history_in(line)] == []


def test_no_tracked_file_narrates_the_history_of_the_work():
    hits = [
        f"{name}:{number}: ({', '.join(what)}) {line[:160]}"
        for name, text in sorted(tracked_text_files().items())
        for number, what, line in history_in(text)
    ]
    if hits:  # every hit, untruncated: pytest shortens a long assertion message
        pytest.fail(
            f"{len(hits)} lines narrate the work's history (say what the project is, not how it came to be):\n"
            + "\n".join(hits),
            pytrace=False,
        )
