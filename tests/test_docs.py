"""The documents the code points to exist and say what it cites them for."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "DESIGN.md"
SHARED_DESIGN = ROOT.parent / "shared" / "DESIGN.md"


def test_design_copy_equals_the_shared_one():
    if not SHARED_DESIGN.exists():
        pytest.skip(f"{SHARED_DESIGN} not present (needs ../shared beside the repo)")
    assert DESIGN.read_text(encoding="utf-8") == SHARED_DESIGN.read_text(encoding="utf-8"), \
        "docs/DESIGN.md is out of date: copy ../shared/DESIGN.md over it"


def test_every_design_reference_names_a_section():
    sections = {int(n) for n in re.findall(r"^## (\d+)\. ", DESIGN.read_text(encoding="utf-8"), re.M)}
    cited = {}
    for path in [*ROOT.glob("beliefloc_gym/**/*.py"), *ROOT.glob("localizers/**/*.py"),
                 *ROOT.glob("localizers/**/*.md"), *ROOT.glob("tests/*.py"), ROOT / "README.md"]:
        for n in re.findall(r"DESIGN §(\d+)", path.read_text(encoding="utf-8")):
            cited.setdefault(int(n), []).append(path.relative_to(ROOT).as_posix())
    assert cited, "no DESIGN references found: the pattern is stale"
    missing = {n: files for n, files in cited.items() if n not in sections}
    assert not missing, f"DESIGN sections cited but absent from docs/DESIGN.md: {missing}"


def test_every_relative_link_in_the_markdown_exists():
    # The README showed a figure by a path relative to another folder: a broken image.
    docs = [ROOT / "README.md", *ROOT.glob("docs/**/*.md"), *ROOT.glob("benchmarks/**/*.md"),
            *ROOT.glob("localizers/**/*.md"), *ROOT.glob("examples/**/*.md")]
    broken = []
    for doc in docs:
        for target in re.findall(r"\]\(([^)\s]+)\)", doc.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+://|#|mailto:", target):
                continue
            if not (doc.parent / target.split("#")[0]).exists():
                broken.append(f"{doc.relative_to(ROOT)} -> {target}")
    assert not broken, f"links to files that do not exist: {broken}"
