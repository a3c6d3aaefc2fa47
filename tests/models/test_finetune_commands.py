"""`exotraj train --init-from` and `--features hips-only` through the CLI (synthetic data)."""

import json

import torch

from exotraj.data.channels import FEATURE_PRESETS
from exotraj.models.registry import load_predictor, read_payload

from helpers import models_cli as main

BASE = ["--obs-steps", "50", "--max-steps", "6", "--batch-size", "8", "--val-every", "3", "--threads", "1",
        "--no-progress", "--dataset", "synthetic"]
FLOW = ["--set", "d_model=16", "--set", "n_heads=2", "--set", "enc_layers=1", "--set", "dec_layers=1",
        "--set", "d_ff=32"]


def test_init_from_cli_records_parent_and_transfers(tmp_path, capsys):
    parent = tmp_path / "parent"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S01,S02", "--out", str(parent),
                 *BASE, *FLOW]) == 0
    # same features, frozen encoder: starts from the parent (step 0 = the parent on this validation block)
    child = tmp_path / "child"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(child), *BASE,
                 "--init-from", str(parent), "--freeze-encoder"]) == 0
    log = json.loads((child / "train_log.json").read_text())
    assert log["history"][0]["step"] == 0
    rec = read_payload(child)["extra"]["parent"]
    assert rec["run_dir"] == str(parent.resolve()) and rec["train_subjects"] == ["S01", "S02"]
    assert rec["dataset"] == "synthetic" and rec["frozen"]
    p, c = load_predictor(parent).state_dict(), load_predictor(child).state_dict()
    assert all(torch.equal(c[k], p[k]) for k in p if k.startswith(("net.embed.", "net.enc.")))
    # hips-only from a kang-1imu parent: the trunk transfers, the input layer is new
    hips = tmp_path / "hips"
    assert main(["train", "--model", "fastfm", "--features", "hips-only", "--train-subjects", "S03",
                 "--out", str(hips), *BASE, "--init-from", str(parent)]) == 0
    m = load_predictor(hips)
    assert m.n_features == 4 and read_payload(hips)["extra"]["parent"]["linear_head"] == "refit"
    # another architecture or model is refused with the reason
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "x"), *BASE,
                 "--init-from", str(parent), "--set", "d_model=32"]) == 2
    assert "architecture differs" in capsys.readouterr().err
    assert main(["train", "--model", "tcn", "--train-subjects", "S03", "--out", str(tmp_path / "y"), *BASE,
                 "--init-from", str(parent)]) == 2
    assert "parent is a 'fastfm' model" in capsys.readouterr().err


def test_hips_only_in_train_and_compare(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--model", "linear", "--features", "hips-only", "--train-subjects", "S01",
                 "--out", str(run), *BASE]) == 0
    assert load_predictor(run).feature_names == ("hip_flexion_angle_l_rad", "hip_flexion_angle_r_rad",
                                                 "hip_flexion_velocity_bd_l_rad_s", "hip_flexion_velocity_bd_r_rad_s")
    out = tmp_path / "cmp.json"
    assert main(["compare", "--features", "hips-only", "--models", "linear,fastfm", "--train-subjects", "S01",
                 "--test-subjects", "S02", "--out", str(tmp_path / "runs"), "--json", str(out),
                 "--max-windows", "20", "--latency-n", "3", *BASE, *FLOW]) == 0
    res = json.loads(out.read_text())
    assert [r["model"] for r in res["folds"][0]["results"]] == ["linear", "fastfm"]
    # compare writes runs/<split>/<model>/model.pt: both models, trained on the 4 hip channels
    saved = sorted((tmp_path / "runs").glob("*/*/model.pt"))
    assert [p.parent.name for p in saved] == ["fastfm", "linear"]
    for p in saved:
        assert tuple(read_payload(p.parent)["feature_names"]) == FEATURE_PRESETS["hips-only"]
        assert load_predictor(p.parent).n_features == 4


def test_init_from_cli_refit_toward_parent_l2sp_and_the_fine_tuning_budget(tmp_path):
    from exotraj.models.finetune import FT_LR, FT_MAX_MINUTES

    parent = tmp_path / "parent"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S01,S02", "--out", str(parent),
                 *BASE, *FLOW]) == 0
    child = tmp_path / "child"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(child), *BASE,
                 "--init-from", str(parent), "--refit-head-toward-parent", "--l2sp", "0.1"]) == 0
    extra = read_payload(child)["extra"]
    assert extra["linear_refit"]["toward"] == "parent" and "inf" in extra["linear_refit"]["val_scores"]
    # --max-steps was given and kept; the unset learning rate and time cap are the fine-tuning budget's
    tc = extra["train_config"]
    assert tc["max_steps"] == 6 and tc["lr"] == FT_LR and tc["max_minutes"] == FT_MAX_MINUTES


def test_init_from_rehearses_the_parents_own_data(tmp_path, capsys):
    parent = tmp_path / "parent"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S01,S02", "--out", str(parent),
                 *BASE, *FLOW]) == 0
    # the parent recorded where its data lies (single dataset too), so the child can rehearse it
    assert read_payload(parent)["extra"]["datasets"][0]["dataset"] == "synthetic"
    child = tmp_path / "child"
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(child), *BASE,
                 "--init-from", str(parent), "--rehearsal", "0.25"]) == 0
    rec = read_payload(child)["extra"]["rehearsal"]
    assert rec["share"] == 0.25 and rec["replay_windows"] == round(rec["adapt_windows"] / 3)
    assert rec["data"][-1]["subjects"] == ["S01", "S02"]
    # a parent that does not say what it was trained on: refused when asked for, named in the error
    payload = torch.load(parent / "model.pt", map_location="cpu", weights_only=True)
    payload["extra"].pop("dataset")
    torch.save(payload, parent / "model.pt")
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "c2"), *BASE,
                 "--init-from", str(parent), "--rehearsal", "0.25"]) == 2
    assert "--rehearsal 0" in capsys.readouterr().err
    # the default share where the parent's data is not found: said, and fine-tuned without it
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "c4"), *BASE,
                 "--init-from", str(parent)]) == 0
    assert "rehearsal off" in capsys.readouterr().err
    assert "rehearsal" not in read_payload(tmp_path / "c4")["extra"]
    # a share out of range, or rehearsal without a parent: refused before any work
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "c5"), *BASE,
                 "--init-from", str(parent), "--rehearsal", "1.5"]) == 2
    assert "expected a share in [0, 1), got 1.5" in capsys.readouterr().err
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "c6"), *BASE,
                 "--rehearsal", "0.5"]) == 2
    assert "needs --init-from" in capsys.readouterr().err
    # 0 turns it off: no record
    assert main(["train", "--model", "fastfm", "--train-subjects", "S03", "--out", str(tmp_path / "c3"), *BASE,
                 "--init-from", str(parent), "--rehearsal", "0"]) == 0
    assert "rehearsal" not in read_payload(tmp_path / "c3")["extra"]
