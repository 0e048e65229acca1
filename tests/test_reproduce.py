"""`beliefloc reproduce`, reduced: runs end to end, writes the report, and is reproducible."""

import json

from beliefloc_gym.cli import main


def _per_step(folder, stage):
    data = json.loads((folder / f"{stage}.json").read_text())["results"]
    return {k: v["per_step"]["cell_error"] for k, v in data.items()}


def test_reduced_reproduce_writes_report_and_is_reproducible(tmp_path):
    args = ["reproduce", "--quick", "--scale", "0.01", "--quiet", "--seed", "3"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    a = tmp_path / "a"
    report = (a / "report.md").read_text()
    for needle in ("Table 1", "5.20", "5.37", "paper-50x50", "Speed", "fig9_error_over_time.png"):
        assert needle in report
    for png in ("fig9_error_over_time.png", "fig7_8_beliefs.png", "headings.png", "beliefs_50x50.png",
                "tracking_50x50.png"):
        assert (a / png).stat().st_size > 1000
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    for stage in ("p10_trajectory", "p10_oneshot", "p50_oneshot", "p50_tracking"):
        assert _per_step(a, stage) == _per_step(tmp_path / "b", stage)


def test_reproduce_resume_keeps_finished_stages(tmp_path, capsys):
    out = str(tmp_path / "r")
    args = ["reproduce", "--quick", "--scale", "0.01", "--quiet", "--out", out]
    assert main(args) == 0
    first = _per_step(tmp_path / "r", "p10_oneshot")
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    out_text = capsys.readouterr().out
    assert "p10_oneshot: uniform reused" in out_text and "p50_tracking: tracking reused" in out_text
    assert _per_step(tmp_path / "r", "p10_oneshot") == first
    # the report's run time was this session's seconds, given as the run's
    report = (tmp_path / "r" / "report.md").read_text()
    assert "this session with `--resume`, which reused 18 of 18 localizer runs" in report


def test_reproduce_resume_reruns_what_changed_under_the_same_settings(tmp_path, capsys):
    # Meta used to be seed, n and protocol only: a stage whose scans had changed (another
    # simulator, map or LiDAR under the same seed) or whose checkpoint file had been replaced
    # was reused, with the old scores reported as new.
    out = tmp_path / "r"
    args = ["reproduce", "--quick", "--scale", "0.01", "--quiet", "--out", str(out)]
    assert main(args) == 0
    for stage, key, value in (("p10_oneshot", "episode_sha256", "0" * 64),
                              ("p50_oneshot", "lidar", {"rays": 8}),
                              ("p10_trajectory", "sources", {"neural": "0" * 64})):
        path = out / f"{stage}.json"
        saved = json.loads(path.read_text())
        if key == "sources":
            assert saved["meta"]["sources"]["neural"] is not None     # the shipped checkpoint's digest
            saved["meta"]["sources"].update(value)
        else:
            saved["meta"][key] = value
        path.write_text(json.dumps(saved))
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    text = capsys.readouterr().out
    assert "p10_oneshot: " not in text and "p50_oneshot: " not in text         # whole stages rerun
    assert "p10_trajectory: uniform reused" in text and "p10_trajectory: neural reused" not in text
    assert "p10_headings: uniform reused" in text
    for stage in ("p10_oneshot", "p50_oneshot", "p10_trajectory"):
        meta = json.loads((out / f"{stage}.json").read_text())["meta"]
        assert len(meta["episode_sha256"]) == 64 and meta["episode_sha256"] != "0" * 64
        assert meta["lidar"] != {"rays": 8} and meta["lidar"]["bins"] == 720
        assert "0" * 64 not in meta["sources"].values()


def test_reproduce_resume_reruns_a_label_saved_from_another_spec(tmp_path, capsys):
    # Runs were kept by label alone: p50_traj_oneshot's "one-shot" made with headings=36 (quick)
    # was reused for a plan whose tracking localizer is another spec on the same trajectory,
    # its scores reported under the new spec's title.
    from beliefloc_gym.commands.reproduce import _Stages
    from beliefloc_gym.evaluation import oneshot_episode

    ep = oneshot_episode("paper-10x10", n=6, seed=1)
    first = _Stages(tmp_path, resume=False, progress=False).run(
        "s", ep, ["markov[mode=beam,headings=8]"], labels=["one-shot"])["one-shot"]
    capsys.readouterr()
    again = _Stages(tmp_path, resume=True, progress=False).run("s", ep, ["uniform"], labels=["one-shot"])["one-shot"]
    assert "reused" not in capsys.readouterr().out
    assert again.cell_error.tolist() != first.cell_error.tolist()
    assert json.loads((tmp_path / "s.json").read_text())["meta"]["specs"] == {"one-shot": "uniform"}
    # the same spec again is still reused
    kept = _Stages(tmp_path, resume=True, progress=False).run("s", ep, ["uniform"], labels=["one-shot"])["one-shot"]
    assert "s: one-shot reused" in capsys.readouterr().out
    assert kept.cell_error.tolist() == again.cell_error.tolist()
