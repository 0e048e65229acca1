"""benchmarks/eval_markov.py tracking: stored runs are kept (an interrupted run resumes), a
run over another number of episodes is refused instead of overwriting, --fresh starts over."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import eval_markov  # noqa: E402


@pytest.fixture
def calls(monkeypatch):
    seen = []
    real = eval_markov.tracking_study

    def recording(make, *args, label="", **kwargs):
        seen.append((label, kwargs["bounds"]))
        return real(make, *args, label=label, **kwargs)

    monkeypatch.setattr(eval_markov, "tracking_study", recording)
    return seen


def test_tracking_resumes_and_refuses_other_episode_counts(tmp_path, calls):
    default, paper = "beam K=48 (default)", "paper"
    eval_markov.run_tracking(tmp_path, 1, ["paper-10x10"], only=[default])
    first = json.loads((tmp_path / "tracking.json").read_text())
    assert calls == [(default, True)]                    # the first run computes the twins
    assert (tmp_path / "tracking.md").exists() and (tmp_path / "tracking_paper-10x10.png").exists()

    eval_markov.run_tracking(tmp_path, 1, ["paper-10x10"], only=[default, paper])
    second = json.loads((tmp_path / "tracking.json").read_text())
    assert calls[1:] == [(paper, False)]                 # the default is kept, its twins serve
    assert second[f"paper-10x10/{default}"] == first[f"paper-10x10/{default}"]
    assert second["paper-10x10/twins"] == first["paper-10x10/twins"]
    assert len(second[f"paper-10x10/{paper}"]["far"]) == 1

    with pytest.raises(SystemExit, match="--fresh"):
        eval_markov.run_tracking(tmp_path, 2, ["paper-10x10"], only=[default])
    assert json.loads((tmp_path / "tracking.json").read_text()) == second     # nothing lost

    eval_markov.run_tracking(tmp_path, 1, ["paper-10x10"], only=[paper], fresh=True)
    assert calls[2:] == [(paper, True)]
    runs = {k for k, v in json.loads((tmp_path / "tracking.json").read_text()).items() if "far" in v}
    assert runs == {f"paper-10x10/{paper}"}
