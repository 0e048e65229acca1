"""`beliefloc evaluate` / `beliefloc train` options and resume, and the README's map example."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from beliefloc_gym import builtin_map
from beliefloc_gym.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def _evaluate(out, *extra):
    return main(["evaluate", "-l", "uniform", "--n", "8", "--quiet", "--figures", "0", "--out", str(out), *extra])


# ---------------------------------------------------------------------------- evaluate
@pytest.mark.parametrize("first, second, key", [
    ((), ("--seed", "99"), "seed"),
    ((), ("--max-range", "3"), "lidar"),
    ((), ("--protocol", "trajectory"), "protocol"),
    (("--protocol", "trajectory"), ("--protocol", "trajectory", "--tracking"), "tracking"),
    ((), ("--robot-radius", "1.5"), "episode"),
])
def test_evaluate_resume_refuses_results_made_with_other_settings(tmp_path, capsys, first, second, key):
    out = tmp_path / "ev"
    assert _evaluate(out, *first) == 0
    before = (out / "results.json").read_text()
    capsys.readouterr()
    assert _evaluate(out, *second, "--resume") == 2
    err = capsys.readouterr().err
    assert "other settings" in err and key in err.split("differs in:")[1]
    assert (out / "results.json").read_text() == before  # the old results are not overwritten


def test_evaluate_resume_draws_every_localizer(tmp_path, capsys, monkeypatch):
    from beliefloc_gym.evaluation import figures

    drawn, real = [], figures.belief_panels

    def panels(episode, runs, indices, path, **kw):
        drawn.append(list(runs))
        return real(episode, runs, indices, path, **kw)

    monkeypatch.setattr(figures, "belief_panels", panels)
    out = tmp_path / "ev"
    base = ["evaluate", "--n", "8", "--quiet", "--out", str(out), "--figures", "2"]
    assert main(base + ["-l", "uniform"]) == 0
    assert main(base + ["-l", "uniform", "-l", "markov[mode=paper]", "--resume"]) == 0
    assert "uniform: kept from the previous run" in capsys.readouterr().out
    assert drawn[-1] == ["uniform", "markov[mode=paper]"]
    assert (out / "beliefs.png").stat().st_size > 0
    assert json.loads((out / "results.json").read_text())["meta"]["localizers"] == ["uniform", "markov[mode=paper]"]
    # other figure poses: a requested run is run again, one not requested is left out (and said so)
    assert main(["evaluate", "--n", "8", "--quiet", "--out", str(out), "--figures", "3", "-l", "uniform",
                 "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "uniform: run again" in printed and "leaves out markov[mode=paper]" in printed
    assert drawn[-1] == ["uniform"]


@pytest.mark.parametrize("extra, says", [
    (("--figures", "-1"), "--figures"),
    (("--threshold", "0.5"), "--cell-size"),
    (("--tracking",), "--tracking"),
    (("--dataset", "clouds.npz"), "--protocol dataset"),
    (("--seed", "-1"), "seed"),                      # was gymnasium's Error, a traceback
])
def test_evaluate_rejects_bad_or_ignored_options(tmp_path, capsys, extra, says):
    out = tmp_path / "ev"
    assert main(["evaluate", "-l", "uniform", "--n", "4", "--quiet", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert says in err and "Number of samples" not in err
    assert not (out / "results.json").exists()


def test_an_out_that_is_a_file_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "taken").write_text("mine")
    assert _evaluate(tmp_path / "taken") == 2          # was a FileExistsError traceback
    err = capsys.readouterr().err
    assert err.startswith("beliefloc evaluate: error:") and "Traceback" not in err
    assert (tmp_path / "taken").read_text() == "mine"


def test_evaluate_resume_refuses_a_regenerated_dataset(tmp_path, capsys):
    from beliefloc_gym.data import collect_samples

    data, out = tmp_path / "d.npz", tmp_path / "ev"
    collect_samples(builtin_map("paper-10x10"), 6, seed=1).save(data)
    def evaluate(folder, *extra):
        return main(["evaluate", "-l", "uniform", "--quiet", "--figures", "0", "--out", str(folder),
                     "--protocol", "dataset", "--dataset", str(data), *extra])

    assert evaluate(out) == 0
    collect_samples(builtin_map("paper-10x10"), 6, seed=2).save(data)     # same name, new scans
    assert evaluate(out, "--resume") == 2
    assert "episode_sha256" in capsys.readouterr().err
    # independent poses: zero odometry between them is no trajectory to track
    assert evaluate(tmp_path / "ev2", "--tracking") == 2
    assert "no odometry" in capsys.readouterr().err
    # a dataset's poses are its own: --n, --seed and --robot-radius were ignored silently
    for extra in (("--n", "3"), ("--seed", "5"), ("--robot-radius", "3")):
        assert evaluate(tmp_path / "ev4", *extra) == 2
        assert "--protocol dataset scores every sample" in capsys.readouterr().err
    # a one-step trajectory has no odometry either, and is no mistake
    assert _evaluate(tmp_path / "ev3", "--protocol", "trajectory", "--tracking", "--n", "1") == 0


def _mangle_steps(per):
    per["cell_error"] = per["cell_error"][:3]


def _nan_top1(per):
    per["top1"][0] = float("nan")


def _no_steps(per):
    for values in per.values():
        del values[:]


@pytest.mark.parametrize("mangle", [_mangle_steps, _nan_top1, _no_steps])
def test_evaluate_resume_refuses_mangled_per_step_scores(tmp_path, capsys, mangle):
    # were kept: a run of 3 cell errors (summary n 3, mean over 3 of the 8 poses), a NaN top-1
    # (the table's top-1 nan) or none at all was summarized and saved again as this run's result
    out = tmp_path / "ev"
    assert _evaluate(out) == 0
    path = out / "results.json"
    saved = json.loads(path.read_text())
    mangle(saved["results"]["uniform"]["per_step"])
    path.write_text(mangled := json.dumps(saved))
    capsys.readouterr()
    assert _evaluate(out, "--resume") == 2
    err = capsys.readouterr().err
    assert "is damaged" in err and err.count("\n") == 1
    assert path.read_text() == mangled                 # left as it was, for the user to see


def test_evaluate_resume_refuses_kept_beliefs_of_another_shape(tmp_path, capsys):
    import numpy as np

    out = tmp_path / "ev"
    args = ["evaluate", "-l", "uniform", "--n", "8", "--quiet", "--figures", "2", "--out", str(out)]
    assert main(args) == 0
    np.savez(out / "results_beliefs.npz", **{"uniform|0": np.ones((3, 3)), "uniform|7": np.ones((3, 3))})
    capsys.readouterr()
    assert main(args + ["--resume"]) == 2          # was a traceback from the figure (masked_where shapes)
    err = capsys.readouterr().err
    assert "results_beliefs.npz is damaged" in err and "(12, 12)" in err and "Traceback" not in err


def test_evaluate_resume_keeps_results_saved_before_the_episode_hash(tmp_path, capsys):
    out = tmp_path / "ev"
    assert _evaluate(out) == 0
    path = out / "results.json"
    saved = json.loads(path.read_text())
    for key in ("episode_sha256", "sources"):          # what results.json held before this change
        del saved["meta"][key]
    path.write_text(json.dumps(saved))
    capsys.readouterr()
    assert _evaluate(out, "--resume") == 0
    assert "kept from the previous run" in capsys.readouterr().out


def test_evaluate_resume_reruns_a_localizer_whose_checkpoint_changed(tmp_path, capsys):
    pytest.importorskip("torch")
    from localizers.neural.checkpoint import resolve_checkpoint

    ckpt, out = tmp_path / "mine.pt", tmp_path / "ev"
    shutil.copy(resolve_checkpoint("paper-10x10"), ckpt)
    spec = f"neural[checkpoint={ckpt}]"
    assert main(["evaluate", "-l", spec, "--n", "4", "--quiet", "--figures", "0", "--out", str(out)]) == 0
    again = ["evaluate", "-l", spec, "--n", "4", "--quiet", "--figures", "0", "--out", str(out), "--resume"]
    capsys.readouterr()
    assert main(again) == 0
    assert "kept from the previous run" in capsys.readouterr().out
    with open(ckpt, "ab") as f:          # a different file under the same name (it still loads)
        f.write(b"\0")
    assert main(again) == 0
    assert "checkpoint file changed" in capsys.readouterr().out


@pytest.mark.parametrize("extra, says", [
    (("--chunk-size", "0"), "--chunk-size"), (("--workers", "0"), "workers (processes) must be an integer >= 1"),
    (("--workers", "-2"), "workers (processes) must be an integer >= 1"),
    (("--family", "rooms", "--map-cell-size", "4"), "--map-cell-size"),
    (("--seed", "-1"), "--seed must be an integer >= 0, got -1"),     # was numpy's "expected non-negative integer"
    # options of generated maps, given for one map: were silently ignored
    (("--cell-size", "1"), "--cell-size applies to generated maps (--family)"),
    # the default's own value, given: compared with the default it passed, and was ignored
    (("--map", "paper-50x50", "--cell-size", "2"), "--cell-size applies to generated maps (--family)"),
    (("--map", "paper-50x50", "--family-size", "20:30"), "--family-size applies to generated maps (--family)"),
    (("--samples-per-map", "5", "--cell-size", "4"), "--cell-size, --samples-per-map apply to generated maps"),
])
def test_collect_refuses_options_it_would_replace_or_ignore(tmp_path, capsys, extra, says):
    assert main(["collect", "-n", "10", "--out", str(tmp_path / "c.npz"), "--no-progress", *extra]) == 2
    assert says in capsys.readouterr().err


# ---------------------------------------------------------------------------- train
@pytest.fixture
def tiny_dataset(tmp_path):
    pytest.importorskip("torch")
    from beliefloc_gym.data import collect_samples

    path = tmp_path / "d.npz"
    collect_samples(builtin_map("paper-10x10"), 40, seed=4).save(path)
    return path


@pytest.mark.parametrize("flag, says", [("--epochs", "epochs"), ("--batch-size", "batch_size"), ("--lr", "lr")])
def test_train_rejects_zero_instead_of_using_the_default(tmp_path, tiny_dataset, capsys, flag, says):
    out = tmp_path / "m.pt"
    # --max-minutes keeps a run that wrongly starts (the default in place of 0) short
    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), flag, "0", "--max-minutes", "0.001",
                 "--no-progress"]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("extra, says", [
    # the polar network's sizes: were ZeroDivisionError / torch RuntimeError tracebacks, a numpy
    # reshape message, or (--channels 0, --scan-convs -1) a useless checkpoint
    (("--sectors", "0"), "sectors must be an integer >= 1, got 0"),
    (("--sectors", "-8"), "sectors must be an integer >= 1, got -8"),
    (("--sectors", "7"), "sectors must divide the 720 scan bins"),
    (("--sub", "0"), "sub must be an integer >= 1, got 0"),
    (("--sub", "-1"), "sub must be an integer >= 1, got -1"),
    (("--channels", "0"), "channels must be an integer >= 1, got 0"),
    (("--hidden", "0"), "hidden must be an integer >= 1, got 0"),
    (("--scan-convs", "-1"), "scan_convs must be an integer >= 0, got -1"),
    (("--maps-per-batch", "0"), "maps_per_batch must be an integer >= 1, got 0"),
    # the schedule and the time limit: were accepted (a negative factor made the LR negative)
    (("--lr-factor", "-1"), "lr_factor must be a finite number in (0.0, 1.0), got -1.0"),
    (("--lr-factor", "0"), "lr_factor must be a finite number in (0.0, 1.0), got 0.0"),
    (("--min-lr", "-1"), "min_lr must be a finite number >= 0.0, got -1.0"),
    (("--min-lr", "nan"), "min_lr must be a finite number >= 0.0, got nan"),
    (("--max-minutes", "-1"), "max_minutes must be a finite number of minutes > 0.0, got -1.0"),
    (("--max-minutes", "0"), "max_minutes must be a finite number of minutes > 0.0, got 0.0"),
    (("--max-minutes", "nan"), "max_minutes must be a finite number of minutes > 0.0, got nan"),
    (("--seed", "-1"), "seed must be an integer in [0, "),            # was "expected non-negative integer"
])
def test_train_refuses_bad_values_in_one_line(tmp_path, tiny_dataset, capsys, extra, says):
    out = tmp_path / "m.pt"
    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), "--arch", "polar", "--epochs", "1",
                 "--no-progress", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("beliefloc train: error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert says in err
    assert not out.exists()


def test_train_out_under_a_file_says_the_parent_is_not_a_folder(tmp_path, tiny_dataset, capsys):
    (tmp_path / "file").write_text("mine")
    for out in (tmp_path / "file" / "t.pt", tmp_path / "file" / "sub" / "t.pt"):
        assert main(["train", "--data", str(tiny_dataset), "--out", str(out), "--epochs", "1", "--no-progress"]) == 2
        err = capsys.readouterr().err                # was "[Errno 17] File exists: 'file'"
        assert f"{tmp_path / 'file'} is a file, not a folder" in err and "File exists" not in err
    assert (tmp_path / "file").read_text() == "mine"


def test_train_prints_the_resumable_state_it_writes(tmp_path, tiny_dataset, capsys):
    from localizers.neural.training import last_path

    out = tmp_path / "run.v2" / "model"  # a dot in the folder, none in the file name
    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), "--epochs", "1", "--no-progress"]) == 0
    assert last_path(out).is_file()
    assert f"(resumable state: {last_path(out)})" in capsys.readouterr().out


def test_train_never_overwrites_its_data_or_an_earlier_run(tmp_path, tiny_dataset, capsys):
    base = ["train", "--data", str(tiny_dataset), "--epochs", "1", "--no-progress"]
    before = tiny_dataset.read_bytes()
    assert main([*base, "--out", str(tiny_dataset)]) == 2                 # it became a checkpoint
    assert "training data" in capsys.readouterr().err and tiny_dataset.read_bytes() == before
    out = tmp_path / "m.pt"
    assert main([*base, "--out", str(out)]) == 0
    first = out.read_bytes()
    assert main([*base, "--out", str(out), "--seed", "1"]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_bytes() == first
    assert main([*base, "--out", str(tmp_path)]) == 2                    # a folder, after an epoch before
    assert "folder" in capsys.readouterr().err


def test_a_run_that_never_improves_leaves_the_old_checkpoint(tmp_path, tiny_dataset, capsys):
    out = tmp_path / "m.pt"
    base = ["train", "--data", str(tiny_dataset), "--out", str(out), "--epochs", "1", "--no-progress"]
    assert main(base) == 0
    first = out.read_bytes()
    # a NaN loss from the first step: it re-saved the old weights under this run's command
    assert main([*base, "--overwrite", "--lr", "1e30", "--activation", "relu"]) == 2
    assert "improved" in capsys.readouterr().err
    assert out.read_bytes() == first
    # and it left its diverged state as m.last.pt, beside the old run's checkpoint: --resume
    # with the old run's settings was refused, with the new ones it continued the NaN network
    from localizers.neural.training import last_path

    assert not last_path(out).exists()


# ---------------------------------------------------------------------------- README
def test_readme_maps_example_runs(tmp_path, monkeypatch):
    text = README.read_text(encoding="utf-8")
    block = re.search(r"## Maps\n\n```python\n(.*?)```", text, re.S).group(1)
    data = Path(__file__).resolve().parents[1] / "beliefloc_gym" / "maps" / "data"
    shutil.copy(data / "lse_arena.pgm", tmp_path / "lse_arena.pgm")
    shutil.copy(data / "lse_arena.yaml", tmp_path / "site.yaml")
    (tmp_path / "maze.txt").write_text("######\n#....#\n#.##.#\n#....#\n######\n")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(block, "README.md (Maps)", "exec"), scope)
    assert scope["m"].name == "maze"


@pytest.mark.parametrize("arch, extra, says", [
    # each was accepted and ignored: --arch polar --loss kl trained with the polar network's NLL
    ("polar", ("--loss", "kl"), "--loss applies to the paper network"),
    ("polar", ("--mask-occupied", "--dropout", "0.3"), "--dropout, --mask-occupied apply to the paper network"),
    ("polar", ("--augment-rotations",), "--augment-rotations applies to the paper network"),
    ("paper", ("--sectors", "16"), "--sectors applies to the polar network"),
    ("paper", ("--maps-per-batch", "2"), "--maps-per-batch applies to the polar network"),
    (None, ("--hidden", "32"), "this run trains the paper network"),       # a one-map dataset's default
])
def test_train_refuses_options_of_the_other_architecture(tmp_path, tiny_dataset, capsys, arch, extra, says):
    out = tmp_path / "m.pt"
    chosen = () if arch is None else ("--arch", arch)
    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), *chosen, "--epochs", "1",
                 "--no-progress", *extra]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1
    assert not out.exists()


def _train(tiny_dataset, out, *extra):
    """Train with ``extra``; the checkpoint's weights_dtype and state dict."""
    from localizers.neural import load_checkpoint

    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), "--no-progress", *extra]) == 0
    obj = load_checkpoint(out)
    return obj["config"]["weights_dtype"], obj["state_dict"]


def _same(a, b):
    import torch

    return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]) for k in a)


def test_train_resume_refuses_to_drop_half(tmp_path, tiny_dataset, capsys):
    """--half rounds the best checkpoint in place: resumed without it (here a finished run, no
    epoch to train), the rounded weights were re-saved as float32 weights."""
    out = tmp_path / "m.pt"
    _, halved = _train(tiny_dataset, out, "--epochs", "1", "--half")
    before = out.read_bytes()
    assert main(["train", "--data", str(tiny_dataset), "--out", str(out), "--epochs", "1", "--no-progress",
                 "--resume"]) == 2
    err = capsys.readouterr().err
    assert "stored with --half (float16 weights" in err and "this run is without --half" in err
    assert err.count("\n") == 1 and out.read_bytes() == before
    dtype, again = _train(tiny_dataset, out, "--epochs", "1", "--resume", "--half")     # with it: as it was
    assert dtype == "float16" and _same(again, halved)


@pytest.mark.parametrize("first", [(), ("--half",)])
def test_train_resume_with_half_ends_as_the_uninterrupted_half_run(tmp_path, tiny_dataset, first):
    """Training and its resumable state are float32 whatever --half says: a run resumed with
    --half ships the uninterrupted --half run's weights, bit for bit."""
    straight = _train(tiny_dataset, tmp_path / "a.pt", "--epochs", "3", "--half")
    _train(tiny_dataset, tmp_path / "b.pt", "--epochs", "1", *first)
    resumed = _train(tiny_dataset, tmp_path / "b.pt", "--epochs", "3", "--resume", "--half")
    assert straight[0] == resumed[0] == "float16" and _same(straight[1], resumed[1])
