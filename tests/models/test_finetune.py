"""Fine-tuning: starts from the parent's weights, records the parent, transfers the trunk or refuses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from exotraj.errors import ExotrajError
from exotraj.models.finetune import build_finetune, init_from, input_keys
from exotraj.models.registry import build_predictor, load_predictor, read_payload
from exotraj.models.train import TrainConfig, fit_normalizer, train_predictor, validation_loss, val_rows

from helpers import FEATURES, TIMING, TINY, sinusoid_trials, windows

HIPS = FEATURES[:4]


def _parent(tmp_path, name="fastfm", feats=FEATURES, steps=30):
    P = sinusoid_trials(3, seed=0)
    ws = windows(P, frac=(0.0, 0.8))
    model = build_predictor(name, "cpu", TIMING, feats, fit_normalizer(ws), **TINY[name])
    train_predictor(model, ws, windows(P, frac=(0.8, 1.0), stride=3),
                    TrainConfig(max_steps=steps, batch_size=16, val_every=10, warmup_steps=2, ema=0.0),
                    tmp_path / "parent", extra={"dataset": "synthetic", "train_subjects": ["S00", "S01", "S02"]},
                    progress=False)
    return tmp_path / "parent", P


def _new_data(seed=7):
    """Another 'device': other frequencies and offsets, so its normalisation differs."""
    P = sinusoid_trials(2, seed=seed)
    for p in P:
        p.features[:, :2] += 0.1
        p.targets[:, :2] += 0.1
    return P


@pytest.mark.parametrize("name", ["fastfm", "tcn"])
def test_first_evaluation_equals_parent(tmp_path, name):
    parent_dir, _ = _parent(tmp_path, name)
    parent = load_predictor(parent_dir)
    Q = _new_data()
    tr, va = windows(Q, frac=(0.0, 0.7)), windows(Q, frac=(0.75, 1.0), stride=3)
    model, rec = build_finetune(parent_dir, FEATURES, fit_normalizer(tr))
    obs, _ = va.gather(np.arange(len(va)))
    np.testing.assert_allclose(model.predict(obs), parent.predict(obs), rtol=0, atol=1e-6)
    v_parent = validation_loss(parent, va, val_rows(va, 2048), torch.device("cpu"))
    s = train_predictor(model, tr, va, TrainConfig(max_steps=5, batch_size=8, val_every=5, warmup_steps=1),
                        tmp_path / "child", extra={"parent": rec}, progress=False, start_eval=True)
    first = s["history"][0]
    assert first["step"] == 0 and first["val_loss"] == pytest.approx(v_parent, rel=1e-6)
    # the saved model is the best state of the run (step 0 included), scored here independently
    child = load_predictor(tmp_path / "child")
    assert s["best_val"] == min(h["val_loss"] for h in s["history"])
    assert validation_loss(child, va, val_rows(va, 2048), torch.device("cpu")) == pytest.approx(s["best_val"], rel=1e-5)
    saved = read_payload(tmp_path / "child")["extra"]["parent"]
    assert saved["run_dir"] == str(parent_dir.resolve())
    assert saved["dataset"] == "synthetic" and saved["train_subjects"] == ["S00", "S01", "S02"]
    assert "git_commit" in saved and saved["linear_head"] == "parent" and saved["normalization"] == "parent"


def test_training_that_only_hurts_keeps_the_parent(tmp_path):
    """The start counts as a candidate: when every trained state is worse on validation, the saved
    fine-tuned model is the parent itself."""
    parent_dir, _ = _parent(tmp_path)
    parent = load_predictor(parent_dir)
    Q = _new_data()
    tr, va = windows(Q, frac=(0.0, 0.7)), windows(Q, frac=(0.75, 1.0), stride=3)
    model, rec = build_finetune(parent_dir, FEATURES, fit_normalizer(tr))
    s = train_predictor(model, tr, va, TrainConfig(max_steps=4, batch_size=8, val_every=2, warmup_steps=0, lr=5.0,
                                                    ema=0.0), tmp_path / "child", extra={"parent": rec},
                        progress=False, start_eval=True)
    assert [h["step"] for h in s["history"]] == [0, 2, 4]
    assert all(h["val_loss"] > s["history"][0]["val_loss"] for h in s["history"][1:])  # lr 5: only worse
    assert s["best_step"] == 0
    obs, _ = va.gather(np.arange(len(va)))
    np.testing.assert_allclose(load_predictor(tmp_path / "child").predict(obs), parent.predict(obs), rtol=0, atol=1e-6)


def test_keeps_parent_normalization_unless_refit(tmp_path):
    parent_dir, _ = _parent(tmp_path)
    parent = load_predictor(parent_dir)
    Q = _new_data()
    norm = fit_normalizer(windows(Q))
    kept, _ = build_finetune(parent_dir, FEATURES, norm)
    assert torch.equal(kept.feat_mean, parent.feat_mean) and torch.equal(kept.targ_std, parent.targ_std)
    np.testing.assert_allclose(kept.normalizer.feat_mean, parent.feat_mean.numpy())
    refit, rec = build_finetune(parent_dir, FEATURES, norm, refit_normalization=True)
    np.testing.assert_allclose(refit.feat_mean.numpy(), norm.feat_mean, rtol=1e-6)
    # the linear part reads normalised inputs: it is cleared for the closed-form refit
    assert float(refit.anchor_head.lam) == 0.0 and rec["linear_head"] == "refit"
    # the network weights are still the parent's
    psd = parent.state_dict()
    assert all(torch.equal(v, psd[k]) for k, v in refit.state_dict().items() if k.startswith("net."))


def test_other_features_transfer_trunk_reinit_inputs(tmp_path):
    parent_dir, _ = _parent(tmp_path)
    parent = load_predictor(parent_dir)
    Q = _new_data()
    hips = [type(p)(trial=p.trial, features=p.features[:, :4].copy(), targets=p.targets) for p in Q]
    model, rec = build_finetune(parent_dir, HIPS, fit_normalizer(windows(hips)))
    keys = input_keys(model)
    assert any(k.startswith("net.embed.mlp.0") for k in keys)
    psd, msd = parent.state_dict(), model.state_dict()
    for k, v in msd.items():
        if k in keys or k.startswith("anchor_head.") or k in ("feat_mean", "feat_std"):
            continue
        assert torch.equal(v, psd[k]), k  # the trunk is the parent's
    assert rec["same_features"] is False and rec["linear_head"] == "refit" and rec["reinitialised"]
    assert float(model.anchor_head.lam) == 0.0
    # it trains (the head is refitted first) and predicts with 4 inputs
    s = train_predictor(model, windows(hips, frac=(0, 0.7)), windows(hips, frac=(0.75, 1), stride=3),
                        TrainConfig(max_steps=3, batch_size=8, val_every=3, warmup_steps=1), None, progress=False,
                        start_eval=True)
    assert s["linear_fit"] is not None and float(model.anchor_head.lam) > 0
    obs, _ = windows(hips).gather([0, 1])
    assert model.predict(obs).shape == (2, TIMING.pred_steps, 4)


def test_refusals(tmp_path):
    parent_dir, _ = _parent(tmp_path)
    Q = _new_data()
    hips = [type(p)(trial=p.trial, features=p.features[:, :4].copy(), targets=p.targets) for p in Q]
    m = build_predictor("fastfm", "cpu", TIMING, HIPS, fit_normalizer(windows(hips)), **TINY["fastfm"])
    with pytest.raises(ExotrajError, match=r"other input channels.*refusing"):
        init_from(m, parent_dir, on_feature_change="refuse")
    other = build_predictor("fastfm", "cpu", TIMING, FEATURES, None, **dict(TINY["fastfm"], d_model=32))
    with pytest.raises(ExotrajError, match=r"architecture differs.*d_model: parent 16, here 32"):
        init_from(other, parent_dir)
    tcn = build_predictor("tcn", "cpu", TIMING, FEATURES, None, **TINY["tcn"])
    with pytest.raises(ExotrajError, match=r"parent is a 'fastfm' model.*--model fastfm"):
        init_from(tcn, parent_dir)
    with pytest.raises(ExotrajError, match=r"no saved model"):
        init_from(tcn, tmp_path / "nowhere")


def test_freeze_encoder(tmp_path):
    parent_dir, _ = _parent(tmp_path)
    Q = _new_data()
    model, rec = build_finetune(parent_dir, FEATURES, fit_normalizer(windows(Q)), freeze_encoder=True)
    enc0 = {k: v.clone() for k, v in model.state_dict().items() if k.startswith(("net.embed.", "net.enc."))}
    # the rest of the network (decoder or field head): trained
    dec0 = {k: v.detach().clone() for k, v in model.named_parameters() if not k.startswith(("net.embed.", "net.enc"))}
    assert rec["frozen"] and all(k.startswith(("net.embed.", "net.enc")) for k in rec["frozen"])
    train_predictor(model, windows(Q, frac=(0, 0.7)), windows(Q, frac=(0.75, 1), stride=3),
                    TrainConfig(max_steps=5, batch_size=8, val_every=100, warmup_steps=1, ema=0.0, lr=1e-2), None,
                    progress=False)
    sd = model.state_dict()
    assert all(torch.equal(sd[k], v) for k, v in enc0.items())
    assert any(not torch.equal(sd[k], v) for k, v in dec0.items())


def _as_older_exotraj(run_dir, *drop):
    """Rewrite the run's checkpoint as an older exotraj wrote it: without the config options ``drop``."""
    path = run_dir / "model.pt"
    payload = torch.load(path, map_location="cpu", weights_only=True)
    for k in drop:
        payload["config"].pop(k)
    torch.save(payload, path)


def _fit_child(parent_dir, name, Q, out):
    """``exotraj train --init-from`` on the new data (models.fit, the command's path)."""
    from exotraj.data.preprocess import PreprocessConfig
    from exotraj.data.splits import Split
    from exotraj.models.fit import FitRecipe, fit_predictor

    split = Split("ft", train=windows(Q, frac=(0.0, 0.7)).segments, val=windows(Q, frac=(0.75, 1.0)).segments,
                  train_subjects=["S00", "S01"])
    recipe = FitRecipe(train=TrainConfig(max_steps=2, batch_size=8, val_every=1, warmup_steps=0, num_threads=1),
                       init_from=parent_dir, progress=False)
    return fit_predictor(name, Q, split, PreprocessConfig(features="kang-1imu"), recipe, out, log=lambda *a: None)


def test_parent_saved_before_loss_weight_fine_tunes_with_step(tmp_path):
    """Written before ``loss_weight`` existed, a parent was trained with equal weights ("step"): it
    loads so, and its fine-tuned children train so too (build_finetune and train --init-from)."""
    parent_dir, _ = _parent(tmp_path, "tcn", steps=10)
    _as_older_exotraj(parent_dir, "loss_weight")
    assert load_predictor(parent_dir).config.loss_weight == "step"
    Q = _new_data()
    model, _ = build_finetune(parent_dir, FEATURES, fit_normalizer(windows(Q)))
    assert model.config.loss_weight == "step"
    child, s = _fit_child(parent_dir, "tcn", Q, tmp_path / "child")
    assert child.config.loss_weight == "step" and s["history"][0]["step"] == 0
    assert read_payload(tmp_path / "child")["config"]["loss_weight"] == "step"


def test_parent_saved_before_the_anchored_head_fine_tunes_as_itself(tmp_path):
    """Written before the anchored head existed (absolute outputs, the flow models' velocity
    field, no gate, no recent tokens), a parent fine-tunes as that model: its child starts from
    the parent's predictions and keeps the absolute head."""
    P = sinusoid_trials(3, seed=0)
    ws = windows(P, frac=(0.0, 0.8))
    old = build_predictor("fastfm", "cpu", TIMING, FEATURES, fit_normalizer(ws), **TINY["fastfm"], head="absolute",
                          rel_inputs=False, consistency=0.0, pred="v", traj_gate=False, recent=0)
    train_predictor(old, ws, windows(P, frac=(0.8, 1.0), stride=3),
                    TrainConfig(max_steps=10, batch_size=16, val_every=10, warmup_steps=2, ema=0.0),
                    tmp_path / "parent", progress=False)
    parent_dir = tmp_path / "parent"
    _as_older_exotraj(parent_dir, "head", "lin_lags", "rel_inputs", "consistency", "loss_weight", "pred",
                      "traj_gate", "recent", "temperature")
    parent = load_predictor(parent_dir)
    assert parent.anchor_head is None and parent.config.pred == "v"
    Q = _new_data()
    model, rec = build_finetune(parent_dir, FEATURES, fit_normalizer(windows(Q)))
    assert model.config.head == "absolute" and model.config.pred == "v" and not model.config.traj_gate
    obs, _ = windows(Q, stride=50).gather(np.arange(4))
    np.testing.assert_allclose(model.predict(obs), parent.predict(obs), rtol=0, atol=1e-6)
    child, s = _fit_child(parent_dir, "fastfm", Q, tmp_path / "child")
    assert child.anchor_head is None and read_payload(tmp_path / "child")["config"]["head"] == "absolute"


# -- fine-tuning with little data ------------------------------------------------------------------
def test_refit_toward_parent_is_the_ridge_toward_w0_and_never_worse_on_validation(tmp_path):
    from exotraj.models.finetune import refit_head_toward_parent

    parent_dir, _ = _parent(tmp_path)
    Q = _new_data()
    tr, va = windows(Q, frac=(0.0, 0.7)), windows(Q, frac=(0.75, 1.0), stride=3)
    model, _ = build_finetune(parent_dir, FEATURES, fit_normalizer(tr))
    W0 = model.anchor_head.W.clone()
    v_parent = validation_loss(model, va, val_rows(va, 2048), torch.device("cpu"))
    # lambda -> infinity is the parent's part itself
    info = refit_head_toward_parent(model, tr, va, lambdas=(float("inf"),))
    assert torch.equal(model.anchor_head.W, W0) and info["lambda"] == float("inf")
    # a huge lambda stays at W0, a tiny one moves away from it: the closed form pulls toward W0
    refit_head_toward_parent(model, tr, va, lambdas=(1e9,))
    assert torch.allclose(model.anchor_head.W, W0, atol=1e-5)
    refit_head_toward_parent(model, tr, va, lambdas=(1e-6,))
    assert not torch.allclose(model.anchor_head.W, W0, atol=1e-3)
    # chosen on validation with the parent's part among the candidates: never worse than the parent
    model, _ = build_finetune(parent_dir, FEATURES, fit_normalizer(tr))
    info = refit_head_toward_parent(model, tr, va)
    v = validation_loss(model, va, val_rows(va, 2048), torch.device("cpu"))
    assert v <= v_parent + 1e-9 and v == pytest.approx(min(info["val_scores"].values()), rel=1e-6)
    assert info["val_scores"]["inf"] == pytest.approx(v_parent, rel=1e-6)


def test_l2sp_pulls_the_fine_tuned_weights_toward_the_parent(tmp_path):
    from exotraj.models.finetune import add_l2sp

    parent_dir, _ = _parent(tmp_path)
    Q = _new_data()
    tr = windows(Q, frac=(0.0, 0.7))
    p0 = {k: v.detach().clone() for k, v in load_predictor(parent_dir).named_parameters()}

    def drift(weight):
        torch.manual_seed(0)
        model, _ = build_finetune(parent_dir, FEATURES, fit_normalizer(tr))
        add_l2sp(model, weight)
        obs, tgt = tr.gather(np.arange(8))
        o, y = model.normalize_obs(torch.from_numpy(obs)), model.normalize_target(torch.from_numpy(tgt))
        _, logs = model.loss(o, y)
        if weight:
            assert logs["l2sp"] == 0.0  # no penalty at the parent's weights
        train_predictor(model, tr, None, TrainConfig(max_steps=30, batch_size=8, warmup_steps=0, lr=1e-2, ema=0.0,
                                                     weight_decay=0.0, seed=0, num_threads=1), progress=False)
        return sum(float((p.detach() - p0[k]).pow(2).sum()) for k, p in model.named_parameters())

    assert drift(1e3) < 0.2 * drift(0.0)


def test_finetune_budget_scales_with_the_data_and_keeps_given_fields():
    from exotraj.models.finetune import FT_LR, FT_MAX_MINUTES, FT_MAX_STEPS, FT_MIN_STEPS, finetune_budget

    base = TrainConfig()
    one, five = finetune_budget(base, 1.0), finetune_budget(base, 5.0)
    assert FT_MIN_STEPS <= one.max_steps < five.max_steps <= FT_MAX_STEPS
    assert finetune_budget(base, 1000.0).max_steps == FT_MAX_STEPS
    assert one.max_minutes == FT_MAX_MINUTES and one.lr == FT_LR < base.lr
    assert one.warmup_steps < one.max_steps and one.val_every < one.max_steps
    kept = finetune_budget(TrainConfig(max_steps=7, lr=5e-3), 1.0, given={"max_steps", "lr"})
    assert kept.max_steps == 7 and kept.lr == 5e-3 and kept.max_minutes == FT_MAX_MINUTES
