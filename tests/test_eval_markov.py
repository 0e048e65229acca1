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


def test_tracking_tables_take_the_bounds_from_the_most_episodes(tmp_path):
    # `--only paper` first (a quarter of the episodes), the default later: the default's
    # twins (all episodes) replace the stored ones, but the table and figure took the bounds
    # from the first stored run, over its first episode only ("1.000", "means over the 1").
    import numpy as np

    from beliefloc_gym.evaluation.studies import BOUNDS

    steps, kidnap = eval_markov.TRACKING["paper-10x10"][2:]
    share = np.array([1.0, 0.0, 0.0, 0.0])                  # per episode; mean 0.25
    per_phase = lambda col: {"start": np.repeat(col[:, None], kidnap, 1).tolist(),   # noqa: E731
                             "kidnap": np.repeat(col[:, None], steps - kidnap, 1).tolist()}
    run = lambda e: {"summary": {"ms_per_step": 1.0}, "far": np.zeros((e, steps), int).tolist()}   # noqa: E731
    data = {"paper-10x10/paper": run(1), "paper-10x10/beam K=48 (default)": run(4),
            "paper-10x10/ceiling": {"start": [1.0] * 4, "kidnap": [1.0] * 4},
            "paper-10x10/twins": {"twins": per_phase(share), "twins_walk": per_phase(share),
                                  "tie_keeper": per_phase(np.zeros(4))}}
    eval_markov.render_tracking(tmp_path, data)
    md = (tmp_path / "tracking.md").read_text()
    row = next(line for line in md.splitlines() if BOUNDS["twins"] in line and "| start |" in line)
    assert row.split("|")[3].strip() == "4" and "0.250 | 0.250 | 0.250" in row
    assert "means over the 4 episodes" in md


@pytest.mark.parametrize("argv, match", [
    (["all", "--maps", "lse-arena@0.25"], "no tracking map 'lse-arena@0.25'"),   # was a KeyError after ~50 min
    (["oneshot", "--maps", "paper-50x50, 30 m LiDAR"], "no one-shot map"),
    (["tracking", "--episodes", "0"], "--episodes must be an integer >= 1, got 0"),  # was ZeroDivisionError
    (["variants", "--scale", "0"], "--scale must be a fraction > 0"),                # ran 1 episode per map
])
def test_options_are_checked_before_any_study(argv, match, capsys, monkeypatch):
    for study in ("run_oneshot", "run_dense", "run_tracking", "run_variants"):
        monkeypatch.setattr(eval_markov, study, lambda *a, **k: pytest.fail("a study started"))
    with pytest.raises(SystemExit):
        eval_markov.main(argv + ["--out", "/nonexistent"])
    assert match in capsys.readouterr().err


def test_tracking_refuses_unknown_labels_and_runs_of_other_lengths(tmp_path, calls):
    # A mistyped --only label ran nothing and said nothing.
    with pytest.raises(SystemExit, match="no tracking run labelled 'beam K=48'.*'beam K=48 \\(default\\)'"):
        eval_markov.run_tracking(tmp_path, 1, ["paper-10x10"], only=["beam K=48"])
    with pytest.raises(SystemExit, match="unknown tracking map"):
        eval_markov.run_tracking(tmp_path, 1, ["paper-10x10x"])
    assert calls == []
    # A stored run of other length (TRACKING's steps changed since) was kept and scored on
    # this run's phases.
    default = "paper-10x10/beam K=48 (default)"
    (tmp_path / "tracking.json").write_text(json.dumps({default: {"summary": {"ms_per_step": 1.0},
                                                                  "far": [[0] * 60]}}))
    with pytest.raises(SystemExit, match="holds 1 episodes of 60 scans.*asks for 1 of 80"):
        eval_markov.run_tracking(tmp_path, 1, ["paper-10x10"], only=["beam K=48 (default)"])
    assert calls == []
