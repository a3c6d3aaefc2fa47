import json

import pytest

from helpers import models_cli as main

BASE = ["--obs-steps", "50", "--max-steps", "6", "--batch-size", "8", "--val-every", "3", "--threads", "1",
        "--no-progress"]
FLOW = ["--set", "d_model=16", "--set", "n_heads=2", "--set", "enc_layers=1", "--set", "dec_layers=1",
        "--set", "d_ff=32"]
TINY = BASE + ["--set", "d_model=16", "--set", "n_heads=2", "--set", "enc_layers=1",
        "--set", "dec_layers=1", "--set", "d_ff=32", "--set", "hidden=16", "--set", "layers=1",
        "--set", "channels=16", "--set", "levels=2"]
DATA = ["--dataset", "synthetic"]


def test_train_evaluate_plot_ablate(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--model", "fastfm", *DATA, "--train-subjects", "S01,S02", "--test-subjects", "S03",
                 "--out", str(run), *BASE, *FLOW]) == 0
    assert (run / "model.pt").exists() and (run / "train_log.json").exists()
    # resume continues to a larger budget
    assert main(["train", "--model", "fastfm", *DATA, "--train-subjects", "S01,S02", "--test-subjects", "S03",
                 "--out", str(run), "--resume", *[a if a != "6" else "9" for a in BASE], *FLOW]) == 0
    assert json.loads((run / "train_log.json").read_text())["steps"] == 9
    out = tmp_path / "ev.json"
    assert main(["evaluate", str(run), *DATA, "--nfe", "1,3", "--json", str(out), "--max-windows", "40",
                 "--uncertainty", "3"]) == 0
    ev = json.loads(out.read_text())
    for k in ("ade", "r2_paper", "r2"):
        assert set(ev[k]) == {"angle", "velocity", "combined"} and set(ev[k]["angle"]) == {"20", "40"}
    assert set(ev["latency_ms"]) >= {"median", "p99"} and ev["model"] == "fastfm" and ev["nfe"] == 1
    assert ev["subjects"] == ["S03"] and "3" in ev["by_nfe"] and "uncertainty" in ev
    assert main(["evaluate", str(run), *DATA, "--subjects", "S04", "--json", str(out), "--max-windows", "20"]) == 0
    assert json.loads(out.read_text())["subjects"] == ["S04"]
    png = tmp_path / "p.png"
    assert main(["plot-predictions", str(run), *DATA, "--trial", "S03/" + _first_trial("S03"), "--png", str(png),
                 "--start", "1", "--duration", "1"]) == 0
    assert png.stat().st_size > 1000
    assert main(["ablate", "nfe", str(run), *DATA, "--nfe", "1,2", "--max-windows", "20"]) == 0
    assert "| 2 |" in capsys.readouterr().out


def _first_trial(subject):
    from exotraj.data.readers import load_dataset

    return [t for t in load_dataset("synthetic", None, [subject])][0].name


def test_compare_table_and_loso(tmp_path, capsys):
    md, js = tmp_path / "t.md", tmp_path / "t.json"
    assert main(["compare", *DATA, "--train-subjects", "S01,S02", "--test-subjects", "S03", "--models",
                 "fastfm,fm,lstm,tcn,transformer", "--fm-nfe", "1,3", "--markdown", str(md), "--json", str(js),
                 "--max-windows", "30", "--latency-n", "5", *TINY]) == 0
    text = md.read_text()
    assert "CrossSub ADE (T_p=20)" in text and "InDist ADE (T_p=40)" in text
    for m in ("fastfm", "fm", "lstm", "tcn", "transformer"):
        assert f"| {m} |" in text
    res = json.loads(js.read_text())
    assert len(res["folds"][0]["rows"]) == 6      # fm at two NFEs
    # the budget table has one row per trained run, with its own step count
    budget = text.split("Budget and training of every run:")[1].split("\n\n")[1].splitlines()
    assert len(budget) == 2 + 5
    for r in res["folds"][0]["results"]:
        assert any(line.startswith(f"| {r['model']} (seed {r['seed']}) | {r['train']['steps']} |") for line in budget)
    assert main(["compare", *DATA, "--train-subjects", "S01,S02", "--test-subjects", "S03", "--loso",
                 "--models", "fastfm,lstm", "--json", str(js), "--max-windows", "20", "--latency-n", "3", *BASE, *FLOW,
                 "--set", "hidden=16", "--set", "layers=1"]) == 0
    res = json.loads(js.read_text())
    assert len(res["folds"]) == 3 and {r["folds"] for r in res["loso_summary"]} == {3}
    out = capsys.readouterr().out
    assert "±" in out
    per_fold = out.split("per fold:")[1].strip().splitlines()
    assert [line.split(" | ")[0] for line in per_fold[2:]] == ["| S01", "| S02", "| S03"]
    assert per_fold[0].count("|") == 4            # held-out subject, fastfm NFE 1, lstm


def test_obs_steps_ablation(tmp_path, capsys):
    assert main(["ablate", "obs-steps", *DATA, "--train-subjects", "S01", "--test-subjects", "S02",
                 "--lengths", "20,60", "--max-windows", "20", *BASE[2:], *FLOW]) == 0
    out = capsys.readouterr().out
    assert "| 20 |" in out and "| 60 |" in out


def test_user_errors(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "none"), *DATA]) == 2
    assert "no saved model" in capsys.readouterr().err
    assert main(["train", "--model", "lstm", *DATA, "--train-subjects", "S99", "--out", str(tmp_path / "x")]) == 2
    assert main(["train", "--model", "lstm", *DATA, "--train-subjects", "S01", "--out", str(tmp_path / "x"),
                 "--set", "oops"]) == 2
