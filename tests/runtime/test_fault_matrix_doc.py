"""The fault matrix of docs/hardware.md: at least 15 faults, each row naming tests that exist."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _rows():
    text = (ROOT / "docs/hardware.md").read_text()
    part = text.split("### The fault matrix", 1)[1]
    return [line for line in part.splitlines() if re.match(r"\| \d+ \|", line)]


def test_matrix_has_every_fault_backed_by_a_named_test():
    rows = _rows()
    assert len(rows) >= 15
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 7, row
        refs = re.findall(r"`([\w/.]+\.py)::(\w+)", cells[6]) + [
            (None, n) for n in re.findall(r"`::(\w+)", cells[6])]
        assert refs, f"row {cells[0]} names no test: {row}"
        last_file = None
        for f, name in refs:
            last_file = f or last_file
            path = ROOT / "tests" / (last_file if "/" in last_file else f"runtime/{last_file}")
            assert re.search(rf"^def {name}\(", path.read_text(), re.M), f"row {cells[0]}: {path.name}::{name} missing"
