"""Every script in examples/ runs as documented and prints what its docstring promises."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

CASES = {
    "quickstart.py": ([], ["uniform: mean cell error", "over 50 poses"]),
    "custom_localizer.py": ([], ["uniform ", "return-fraction ", "markov "]),
    "reproduce_table1.py": (["--steps", "12"], ["| `markov[mode=paper]` |", "| `neural` |", "5.20"]),
}


def test_every_example_is_covered():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_example_runs(name, tmp_path):
    args, expected = CASES[name]
    env = dict(os.environ, MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    for text in expected:
        assert text in out.stdout, (text, out.stdout[-2000:])
