"""Transfer: adaptation and test data kept apart, first-k-minutes selection, rows, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from exotraj.cli import main
from exotraj.data.preprocess import PreprocessConfig, prepare_all
from exotraj.data.readers import load_dataset
from exotraj.data.windows import Segment, WindowSet
from exotraj.errors import ConfigError, ExotrajError
from exotraj.evaluation import transfer as T
from exotraj.models.evaluate import evaluate_windows
from exotraj.models.registry import load_predictor
from exotraj.models.train import TrainConfig, val_rows, validation_loss

RATE = 200.0


@pytest.fixture(scope="module")
def prepared():
    return prepare_all(load_dataset("synthetic", None, ["S01", "S02", "S03"]), PreprocessConfig(features="hips-only"))


def _samples(segs):
    return {(s.trial, i) for s in segs for i in range(s.start, s.stop)}


def test_by_subject_plan_is_disjoint_and_takes_the_first_minutes(prepared):
    P = prepared
    cfg = T.TransferConfig(adapt_minutes=(0, 0.5), split="by-subject")
    pools, test = T.plan(P, ["S01"], ["S02", "S03"], cfg, RATE)
    assert {P[s.trial].trial.subject for s in test} == {"S02", "S03"}
    segs = T.first_minutes(P, pools["S01"], 0.5, RATE, "S01")
    assert sum(s.stop - s.start for s in segs) == int(0.5 * 60 * RATE)
    # the first trial in recording order, from its first sample
    first = T.timeline(P, "S01")[0]
    assert segs[0] == Segment(first, 0, int(0.5 * 60 * RATE))
    assert not _samples(segs) & _samples(test)
    assert {P[s.trial].trial.subject for s in segs} == {"S01"}
    with pytest.raises(ConfigError, match="both adaptation and test"):
        T.plan(P, ["S01"], ["S01"], cfg, RATE)
    with pytest.raises(ConfigError, match=r"subject S01 has only 1\.\d\d min"):
        T.first_minutes(P, pools["S01"], 30, RATE, "S01")


def test_by_time_plan_tests_the_last_part_after_a_gap(prepared):
    P = prepared
    cfg = T.TransferConfig(adapt_minutes=(1,), split="by-time", test_fraction=0.4, gap_s=5.0)
    pools, test = T.plan(P, ["S02"], [], cfg, RATE)
    pool = pools["S02"]
    total = sum(len(P[i]) for i in T.timeline(P, "S02"))
    n_test = sum(s.stop - s.start for s in test)
    assert n_test == total - int(round(0.6 * total))
    assert sum(s.stop - s.start for s in pool) == int(round(0.6 * total)) - int(5.0 * RATE)
    assert not _samples(pool) & _samples(test)
    # where pool and test share a trial, the gap lies between them
    for a in pool:
        for t in test:
            if a.trial == t.trial:
                assert t.start - a.stop == int(5.0 * RATE)
    T.check_disjoint(P, pool, test, min_gap=int(5.0 * RATE))
    tr, va = T.train_val(T.first_minutes(P, pool, "all", RATE, "S02"), 0.2, 30, 1000)
    assert not _samples(tr) & _samples(va) and not (_samples(tr) | _samples(va)) & _samples(test)


def test_check_disjoint_refuses_overlap(prepared):
    with pytest.raises(ExotrajError, match="overlap"):
        T.check_disjoint(prepared, [Segment(0, 0, 100)], [Segment(0, 99, 200)])
    with pytest.raises(ExotrajError, match="closer than 10"):
        T.check_disjoint(prepared, [Segment(0, 0, 100)], [Segment(0, 105, 200)], min_gap=10)
    T.check_disjoint(prepared, [Segment(0, 0, 100)], [Segment(1, 0, 100)])


def test_config_validation():
    with pytest.raises(ConfigError, match="expected numbers >= 0 or 'all'"):
        T.TransferConfig(adapt_minutes=("x",))
    with pytest.raises(ConfigError, match="split must be"):
        T.TransferConfig(split="random")
    assert T.TransferConfig(adapt_minutes=("0", "1.5", "all")).adapt_minutes == (0, 1.5, "all")
    with pytest.raises(ConfigError, match=r"--rehearsal: expected a share in \[0, 1\), got 1.0"):
        T.TransferConfig(rehearsal=1.0)


BASE = ["--obs-steps", "50", "--max-steps", "6", "--batch-size", "8", "--val-every", "3", "--threads", "1",
        "--no-progress"]
FLOW = ["--set", "d_model=16", "--set", "n_heads=2", "--set", "enc_layers=1", "--set", "dec_layers=1",
        "--set", "d_ff=32"]


def test_transfer_command_rows_json_plot(tmp_path, capsys):
    src = tmp_path / "src"
    assert main(["train", "--model", "fastfm", "--dataset", "synthetic", "--features", "hips-only",
                 "--train-subjects", "S04,S05", "--out", str(src), *BASE, *FLOW]) == 0
    out, png, md = tmp_path / "t.json", tmp_path / "t.png", tmp_path / "t.md"
    assert main(["transfer", "--source", str(src), "--dataset", "synthetic", "--features", "hips-only",
                 "--adapt-subjects", "S01", "--test-subjects", "S02", "--adapt-minutes", "0,0.3,all",
                 "--json", str(out), "--png", str(png), "--markdown", str(md), "--max-windows", "60",
                 "--max-steps", "4", "--val-every", "2", "--batch-size", "8", "--threads", "1"]) == 0
    res = json.loads(out.read_text())
    assert res["test_subjects"] == ["S02"] and res["source"]["run_dir"] == str(src)
    assert res["source"]["train_subjects"] == ["S04", "S05"]
    modes = [(r["adapt_minutes"], r["mode"]) for r in res["rows"]]
    assert modes[0] == (0, "zero-shot") and (0.3, "fine-tuned") in modes and (0.3, "from-scratch") in modes
    assert sum(r["all_data"] for r in res["rows"]) == 2
    # the zero-shot ADE is `exotraj evaluate`'s ADE of the source on the same windows
    m = load_predictor(src)
    P = prepare_all(load_dataset("synthetic", None, ["S01", "S02"]), PreprocessConfig(features="hips-only"))
    test = [Segment(i, 0, len(p)) for i, p in enumerate(P) if p.trial.subject == "S02"]
    ref = evaluate_windows(m, WindowSet(P, test, m.timing, stride=10), max_windows=60)["ade"]
    assert res["rows"][0]["ade"] == json.loads(json.dumps(ref))
    # fine-tuning started from the source: its first evaluation (step 0) is the source model's
    # validation loss on the adaptation minutes' validation block, computed here independently
    ft = next(r for r in res["rows"] if r["mode"] == "fine-tuned")
    keys = {p.trial.key: i for i, p in enumerate(P)}
    val = [Segment(keys[k], a, b) for k, a, b in res["adaptation"]["0.3"]["val"]]
    va = WindowSet(P, val, m.timing, stride=5)
    v_source = validation_loss(m, va, val_rows(va, TrainConfig().val_windows), torch.device("cpu"))
    assert ft["train"]["first_val"] == pytest.approx(v_source, rel=1e-6)
    assert ft["train"]["best_val"] <= ft["train"]["first_val"]
    # every row at the source's NFE
    assert {r["nfe"] for r in res["rows"]} == {m.nfe} and res["nfe"] == m.nfe
    # adaptation minutes are S01's first ones, the test segments all S02's
    assert all(k.startswith("S01/") for k, _, _ in res["adaptation"]["0.3"]["train"])
    assert all(k.startswith("S02/") for k, _, _ in res["test_segments"])
    assert png.stat().st_size > 0 and "fine-tuned" in md.read_text()
    assert "zero-shot" in capsys.readouterr().out
    assert main(["transfer", "--source", str(src), "--dataset", "synthetic", "--adapt-subjects", "S01",
                 "--test-subjects", "S01", "--adapt-minutes", "0"]) == 2
    assert "both adaptation and test" in capsys.readouterr().err
    assert main(["transfer", "--source", str(src), "--dataset", "synthetic", "--adapt-subjects", "S01",
                 "--test-subjects", "S02", "--set", "d_model=32"]) == 2
    assert "source's architecture" in capsys.readouterr().err


def test_every_row_runs_at_the_sources_nfe(prepared, tmp_path):
    """Zero-shot, fine-tuned and from-scratch rows all at the source checkpoint's NFE, also where
    it is not its config's (here 2 against the config's 1)."""
    from exotraj.models.registry import build_predictor, read_payload
    from exotraj.models.train import fit_normalizer, train_predictor
    from exotraj.timing import Timing

    P = prepared
    feats = tuple(PreprocessConfig(features="hips-only").feature_names)
    timing = Timing(obs_steps=50)
    src_ws = WindowSet(P, [Segment(i, 0, len(p)) for i, p in enumerate(P) if p.trial.subject == "S03"], timing)
    src = build_predictor("fastfm", "cpu", timing, feats, fit_normalizer(src_ws), d_model=16, n_heads=2,
                          enc_layers=1, dec_layers=1, d_ff=32)
    src.nfe = 2
    tcfg = TrainConfig(max_steps=2, val_every=1, batch_size=8, warmup_steps=0, num_threads=1)
    train_predictor(src, src_ws, src_ws, tcfg, tmp_path / "src", progress=False)
    payload = read_payload(tmp_path / "src")
    assert payload["nfe"] == 2 and payload["config"]["nfe"] == 1
    data = T.TransferData(source=P, adapt=P, features=feats)
    cfg = T.TransferConfig(adapt_minutes=(0, 0.3), max_windows=20)
    res = T.run_transfer(tmp_path / "src", data, ["S01"], ["S02"], cfg, tcfg, log=lambda *a: None)
    assert [r["mode"] for r in res["rows"]] == ["zero-shot", "fine-tuned", "from-scratch"]
    assert [r["nfe"] for r in res["rows"]] == [2, 2, 2] and res["nfe"] == 2


# -- recording order, validation blocks, gap, seeds ---------------------------------------------------
def _open_format_trials(tmp_path, starts: dict[str, float], n=400):
    """Open-format trials of subject S01 whose file time stamps start at ``starts[name]``."""
    import pandas as pd

    from exotraj.data.readers.open_format import write_trial
    from exotraj.data.trial import Trial

    t = np.arange(n) / RATE
    for name, t0 in starts.items():
        ch = {"hip_flexion_angle_l_rad": 0.3 * np.sin(t), "hip_flexion_angle_r_rad": 0.3 * np.cos(t)}
        path = write_trial(Trial("S01", name, RATE, ch, np.zeros(n, np.int8)), tmp_path)
        df = pd.read_parquet(path)
        df["time_s"] = df["time_s"] + t0
        df.to_parquet(path, index=False)
    return prepare_all(load_dataset("exotraj", tmp_path), PreprocessConfig(features="hips-only"))


def test_recording_order_follows_the_time_stamps_not_the_keys(tmp_path):
    # sorted keys: a_first, b_second, c_third; recorded: c_third, a_first, b_second
    P = _open_format_trials(tmp_path, {"a_first": 500.0, "b_second": 900.0, "c_third": 100.0})
    order = T.recording_order(P, "S01")
    assert [o["key"] for o in order] == ["S01/c_third", "S01/a_first", "S01/b_second"]
    assert {o["source"] for o in order} == {"first-time-stamp"} and [o["start"] for o in order] == [100, 500, 900]
    # the sidecar's date/clock stamps (the import map's fields) come first where every trial has one
    for name, clock in (("a_first", "120000"), ("b_second", "080000"), ("c_third", "100000")):
        side = tmp_path / "S01" / f"{name}.json"
        meta = json.loads(side.read_text())
        side.write_text(json.dumps(dict(meta, date="20241010", clock=clock)))
    order = T.recording_order(P, "S01")
    assert [o["key"] for o in order] == ["S01/b_second", "S01/c_third", "S01/a_first"]
    assert {o["source"] for o in order} == {"sidecar-clock"}
    # the first minutes follow that order
    cfg = T.TransferConfig(adapt_minutes=(0.01,))
    pools, _ = T.plan(P, ["S01"], [], replace_split(cfg), RATE)
    first = T.first_minutes(P, pools["S01"], 0.01, RATE, "S01")
    assert P[first[0].trial].trial.key == "S01/b_second"


def test_recording_order_follows_the_recorded_start_where_every_trial_has_one(tmp_path):
    # keys a, b, c; file time stamps say c, a, b; the recorded starts (file-name clocks) say b, c, a
    P = _open_format_trials(tmp_path, {"a_first": 500.0, "b_second": 900.0, "c_third": 100.0})
    starts = {"a_first": ("1015", "2024-10-10T10:15:00"), "b_second": ("93015", "2024-10-10T09:30:15"),
              "c_third": ("945", "2024-10-10T09:45:00")}
    for name, (clock, start) in starts.items():
        side = tmp_path / "S01" / f"{name}.json"
        rec = {"date": "20241010", "clock": clock, "start": start, "source": "file name"}
        side.write_text(json.dumps(dict(json.loads(side.read_text()), recorded=rec)))
    order = T.recording_order(P, "S01")
    assert [o["key"] for o in order] == ["S01/b_second", "S01/c_third", "S01/a_first"]
    assert {o["source"] for o in order} == {"recorded-start"}
    assert [o["recorded"]["start"] for o in order] == ["2024-10-10T09:30:15", "2024-10-10T09:45:00",
                                                       "2024-10-10T10:15:00"]
    assert order[1]["start"] - order[0]["start"] == 14 * 60 + 45
    # one trial without a start (a clock that is no time of day): the whole subject falls back
    side = tmp_path / "S01" / "a_first.json"
    meta = json.loads(side.read_text())
    side.write_text(json.dumps(dict(meta, recorded=dict(meta["recorded"], clock="1094", start=None))))
    order = T.recording_order(P, "S01")
    assert [o["key"] for o in order] == ["S01/c_third", "S01/a_first", "S01/b_second"]
    assert {o["source"] for o in order} == {"first-time-stamp"}
    assert order[1]["recorded"]["start"] is None


def replace_split(cfg):
    from dataclasses import replace

    return replace(cfg, split="by-time", test_fraction=0.3, gap_s=0.1)


def test_recording_order_without_time_stamps_is_natural_key_order(prepared):
    from exotraj.data.trial import Trial

    P = []
    for name in ("trial_10", "trial_2", "trial_1"):
        ch = {"hip_flexion_angle_l_rad": np.zeros(10), "hip_flexion_angle_r_rad": np.zeros(10)}
        tr = Trial("S09", name, RATE, ch, np.zeros(10, np.int8))
        P.append(type(prepared[0])(trial=tr, features=np.zeros((10, 2), np.float32), targets=np.zeros((10, 4))))
    order = T.recording_order(P, "S09")
    assert [o["key"] for o in order] == ["S09/trial_1", "S09/trial_2", "S09/trial_10"]
    assert {o["source"] for o in order} == {"trial-key"}


def test_validation_blocks_spread_over_the_minutes_with_guards():
    segs = [Segment(0, 0, 6000), Segment(1, 100, 6100)]  # one subject: 12000 samples over two trials
    tr, va = T.train_val(segs, 0.2, guard=30, block=1000)
    # every 5th block of 1000 samples (the middle one of each group): timeline blocks 2 and 7
    assert va == [Segment(0, 2000, 3000), Segment(1, 1100, 2100)]
    got = _samples(tr)
    assert not got & _samples(va)
    for v in va:  # nothing of training within the guard of a validation block
        assert not {(v.trial, i) for i in range(v.start - 30, v.stop + 30)} & got
    assert len(got) == 12000 - 2000 - 4 * 30
    # validation is spread: one block in the first half of the minutes, one in the second
    assert va[0].trial == 0 and va[1].trial == 1


def _tiny_source(P, tmp_path, subject="S03", nfe=1):
    from exotraj.models.registry import build_predictor
    from exotraj.models.train import fit_normalizer, train_predictor
    from exotraj.timing import Timing

    feats = tuple(PreprocessConfig(features="hips-only").feature_names)
    timing = Timing(obs_steps=50)
    src_ws = WindowSet(P, [Segment(i, 0, len(p)) for i, p in enumerate(P) if p.trial.subject == subject], timing)
    src = build_predictor("fastfm", "cpu", timing, feats, fit_normalizer(src_ws), d_model=16, n_heads=2,
                          enc_layers=1, dec_layers=1, d_ff=32)
    src.nfe = nfe
    tcfg = TrainConfig(max_steps=2, val_every=1, batch_size=8, warmup_steps=0, num_threads=1)
    train_predictor(src, src_ws, src_ws, tcfg, tmp_path / "src", progress=False)
    return tmp_path / "src", feats, tcfg


def test_by_time_run_validates_per_subject_enforces_the_gap_and_averages_seeds(prepared, tmp_path, monkeypatch):
    P = prepared
    src, feats, tcfg = _tiny_source(P, tmp_path)
    data = T.TransferData(source=P, adapt=P, features=feats)
    cfg = T.TransferConfig(adapt_minutes=(0, 0.3), split="by-time", test_fraction=0.3, gap_s=2.0, max_windows=20,
                           seeds=(0, 1), val_block_s=3.0)
    res = T.run_transfer(src, data, ["S01", "S02"], [], cfg, tcfg, log=lambda *a: None)
    # validation blocks from each adaptation subject, not only the last one
    val_subjects = {k.split("/")[0] for k, _, _ in res["adaptation"]["0.3"]["val"]}
    assert val_subjects == {"S01", "S02"}
    assert set(res["adaptation"]["order"]) == {"S01", "S02"}
    # seeds: the row's ade is the mean over its runs and ade_std their sample spread
    ft = next(r for r in res["rows"] if r["mode"] == "fine-tuned")
    assert ft["seeds"] == [0, 1] and [x["seed"] for x in ft["per_seed"]] == [0, 1]
    for g in ("combined", "angle", "velocity"):
        for h in ("20", "40"):
            v = [x["ade"][g][h] for x in ft["per_seed"]]
            assert ft["ade"][g][h] == pytest.approx(np.mean(v))
            assert ft["ade_std"][g][h] == pytest.approx(np.std(v, ddof=1))
    zs = res["rows"][0]
    assert zs["mode"] == "zero-shot" and zs["seeds"] == []
    assert all(v == 0.0 for by_h in zs["ade_std"].values() for v in by_h.values())
    assert "±" in T.markdown_table(res)
    # --gap-s is what the disjointness check enforces: a pool 1 s from the test data is refused at 2 s
    real_plan = T.plan

    def close_plan(P_, a, t, c, rate):
        pools, test = real_plan(P_, a, t, c, rate)
        pools = {s: [Segment(x.trial, x.start, x.stop + int(1.0 * rate)) for x in segs] for s, segs in pools.items()}
        return pools, test

    monkeypatch.setattr(T, "plan", close_plan)
    from dataclasses import replace

    with pytest.raises(ExotrajError, match="closer than 400 samples"):
        T.run_transfer(src, data, ["S01", "S02"], [], replace(cfg, adapt_minutes=("all",), seeds=()), tcfg,
                       log=lambda *a: None)


def test_nfe_option_sets_every_row(prepared, tmp_path):
    P = prepared
    src, feats, tcfg = _tiny_source(P, tmp_path, nfe=1)
    data = T.TransferData(source=P, adapt=P, features=feats)
    cfg = T.TransferConfig(adapt_minutes=(0, 0.3), max_windows=20, nfe=3)
    res = T.run_transfer(src, data, ["S01"], ["S02"], cfg, tcfg, log=lambda *a: None)
    assert [r["nfe"] for r in res["rows"]] == [3, 3, 3] and res["nfe"] == 3


def test_a_legacy_source_fine_tunes_and_trains_from_scratch_with_its_own_loss_weighting(prepared, tmp_path):
    from exotraj.models.registry import read_payload

    P = prepared
    src, feats, tcfg = _tiny_source(P, tmp_path)
    payload = torch.load(src / "model.pt", map_location="cpu", weights_only=True)
    payload["config"].pop("loss_weight")  # as written before the loss weights existed
    torch.save(payload, src / "model.pt")
    data = T.TransferData(source=P, adapt=P, features=feats)
    cfg = T.TransferConfig(adapt_minutes=(0.3,), max_windows=20)
    T.run_transfer(src, data, ["S01"], ["S02"], cfg, tcfg, out_dir=tmp_path / "rows", log=lambda *a: None)
    for mode in ("fine-tuned", "from-scratch"):
        assert read_payload(tmp_path / "rows" / f"{mode}_0.3min")["config"]["loss_weight"] == "step"


def test_fine_tuning_with_rehearsal_mixes_the_sources_own_data(prepared, tmp_path, monkeypatch):
    import exotraj.models.train as MT
    from exotraj.models.rehearsal import parent_training_data
    from exotraj.models.registry import read_payload

    P = prepared
    src, feats, tcfg = _tiny_source(P, tmp_path)
    payload = torch.load(src / "model.pt", map_location="cpu", weights_only=True)
    payload["extra"].update(dataset="synthetic", train_subjects=["S03"])
    torch.save(payload, src / "model.pt")
    replay, record = parent_training_data(src, PreprocessConfig(features="hips-only").to_dict())
    assert {p.trial.subject for p in replay} == {"S03"} and record[0]["dataset"] == "synthetic"
    # the run loads the source's data itself (the default share, None = FT_REHEARSAL = 0.5)
    data = T.TransferData(source=P, adapt=P, features=feats,
                          adapt_preprocess=PreprocessConfig(features="hips-only").to_dict())
    cfg = T.TransferConfig(adapt_minutes=(0.3,), max_windows=20, modes=("fine-tuned", "from-scratch"))
    seen, real_train = [], MT.train_predictor

    def spy(model, train_ws, *a, **k):
        seen.append(train_ws)
        return real_train(model, train_ws, *a, **k)

    monkeypatch.setattr(MT, "train_predictor", spy)
    res = T.run_transfer(src, data, ["S01"], ["S02"], cfg, tcfg, out_dir=tmp_path / "adapted", log=lambda *a: None)
    ft_ws, fs_ws = seen

    def subjects(ws):
        return [ws.prepared[i].trial.subject for i in ws.index[:, 0]]

    assert set(subjects(ft_ws)) == {"S01", "S03"}  # the adaptation person and the source's own subject
    n_s03 = subjects(ft_ws).count("S03")
    assert n_s03 == pytest.approx(len(ft_ws) / 2, abs=1)  # share 0.5 of the windows
    assert set(subjects(fs_ws)) == {"S01"}  # from scratch trains on the adaptation minutes only
    saved = read_payload(res["rows"][0]["run_dir"])["extra"]["rehearsal"]
    assert saved["share"] == 0.5 and saved["replay_windows"] == n_s03
    # a checkpoint that does not say what it was trained on: a clear error naming the way out
    payload["extra"].pop("dataset")
    torch.save(payload, src / "model.pt")
    with pytest.raises(ConfigError, match="--rehearsal 0"):
        parent_training_data(src, PreprocessConfig(features="hips-only").to_dict())
    data = T.TransferData(source=P, adapt=P, features=feats)
    with pytest.raises(ConfigError, match="--rehearsal 0"):  # asked for: refused
        T.run_transfer(src, data, ["S01"], ["S02"], T.TransferConfig(adapt_minutes=(0.3,), rehearsal=0.5,
                                                                     modes=("fine-tuned",)), tcfg, log=print)
    notes = []  # the default: off, with a note
    res = T.run_transfer(src, data, ["S01"], ["S02"], T.TransferConfig(adapt_minutes=(0.3,), max_windows=20,
                                                                       modes=("fine-tuned",)), tcfg, log=notes.append)
    assert any(n.startswith("rehearsal off") for n in notes) and res["adaptation"]["rehearsal"]["share"] == 0.0
