"""The anchored output head, the ``linear`` predictor and the input view shared by the networks."""

import numpy as np
import pytest
import torch

from exotraj.data.channels import FEATURE_PRESETS, TARGET_CHANNELS
from exotraj.models.head import consistency_penalty, fit_head
from exotraj.models.registry import PREDICTORS, build_predictor
from exotraj.models.train import TrainConfig, train_predictor

from helpers import FEATURES, TIMING, TINY, normalizer, sinusoid_trials, windows

LEARNED = [n for n in PREDICTORS if n != "linear"]


def _fitted(name, P, **over):
    torch.manual_seed(0)
    m = build_predictor(name, "cpu", TIMING, FEATURES, normalizer(P), **{**TINY[name], **over})
    fit_head(m, windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=3))
    return m.eval()


@pytest.mark.parametrize("name", LEARNED)
def test_zeroed_network_gives_the_linear_part_exactly(name):
    P = sinusoid_trials()
    m = _fitted(name, P)
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
    obs, _ = windows(P, stride=97).gather(np.arange(6))
    o = m.normalize_obs(torch.from_numpy(obs))
    with torch.no_grad():
        got = m.denormalize_target(m(o))
        want = m.anchor_head.base(o, m.feat_mean, m.feat_std)
        lin = build_predictor("linear", "cpu", TIMING, FEATURES, m.normalizer, lin_lags=m.config.lin_lags)
        lin.anchor_head.load_state_dict(m.anchor_head.state_dict())
        lin_out = lin.denormalize_target(lin(o))
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    torch.testing.assert_close(got, lin_out, atol=1e-5, rtol=0)
    # the anchor: the last observed hip angle is where the change is measured from
    a = obs[:, -1, [FEATURES.index(c) for c in TARGET_CHANNELS[:2]]]
    np.testing.assert_allclose(m.anchor_head.anchor(o, m.feat_mean, m.feat_std)[:, :2].numpy(), a, atol=1e-5)


def test_linear_matches_a_direct_least_squares_solve():
    P = sinusoid_trials(n_trials=2, seed=3)
    tr = windows(P, frac=(0, 0.7))
    m = build_predictor("linear", "cpu", TIMING, FEATURES, normalizer(P), lin_lags=6, lambdas=(1e-12,))
    fit_head(m, tr, None, lambdas=(1e-12,))
    obs, tgt = tr.gather(np.arange(len(tr)))
    o = m.normalize_obs(torch.from_numpy(obs))
    # direct solve: [last-relative lags, last value, 1] -> future minus the last angle
    z = np.concatenate([(obs[:, -6:-1] - obs[:, -1:]).reshape(len(obs), -1), obs[:, -1]], 1)
    z = (z - np.concatenate([np.zeros(5 * len(FEATURES)), m.feat_mean.numpy()])) / np.concatenate(
        [np.tile(m.feat_std.numpy(), 5), m.feat_std.numpy()])
    a = np.zeros((len(obs), 4))
    a[:, :2] = obs[:, -1, :2]
    d = (tgt - a[:, None]).reshape(len(obs), -1)
    Z1 = np.concatenate([z, np.ones((len(z), 1))], 1).astype(np.float64)
    coef, *_ = np.linalg.lstsq(Z1, d.astype(np.float64), rcond=None)
    want = (Z1 @ coef).reshape(-1, TIMING.pred_steps, 4) + a[:, None]
    got = m.predict(obs)
    np.testing.assert_allclose(got, want, atol=2e-4)
    assert float(m.anchor_head.lam) == pytest.approx(1e-12)


def test_linear_is_exact_on_a_pure_sinusoid():
    """A single-frequency sinusoid obeys a linear recurrence: its future is linear in its past."""
    from exotraj.data.preprocess import PreparedTrial
    from exotraj.data.trial import Trial

    fs, n = 200.0, 1500
    t = np.arange(n) / fs
    ph = 2 * np.pi * 1.1 * t
    q = np.stack([0.3 * np.sin(ph), 0.3 * np.sin(ph + np.pi)], 1)
    v = np.stack([0.3 * 2 * np.pi * 1.1 * np.cos(ph), -0.3 * 2 * np.pi * 1.1 * np.cos(ph)], 1)
    feats = ("hip_flexion_angle_l_rad", "hip_flexion_angle_r_rad")
    trial = Trial(subject="S", name="x", sample_rate_hz=fs, channels={f: q[:, j] for j, f in enumerate(feats)},
                  activity=np.ones(n, np.int8))
    P = [PreparedTrial(trial=trial, features=q.astype(np.float32), targets=np.concatenate([q, v], 1))]
    from exotraj.data.normalize import Normalizer

    norm = Normalizer.fit([P[0].features], [P[0].targets])
    m = build_predictor("linear", "cpu", TIMING, feats, norm, lin_lags=4)
    fit_head(m, windows(P, frac=(0, 0.6)), windows(P, frac=(0.6, 1), stride=5))
    obs, tgt = windows(P, frac=(0.6, 1), stride=7).gather(np.arange(20))
    np.testing.assert_allclose(m.predict(obs), tgt, atol=2e-3)


def test_consistency_penalty():
    dt = 0.005
    k = np.arange(10)
    y = np.zeros((1, 10, 4), np.float32)
    y[0, :, 0] = 0.5 * k * dt  # a ramp of 0.5 rad/s ...
    y[0, :, 2] = 0.5           # ... with its velocity: consistent
    y[0, :, 1] = -0.2 * k * dt
    y[0, :, 3] = -0.2
    std = torch.tensor([0.5, 0.5])
    assert float(consistency_penalty(torch.from_numpy(y), dt, std)) == pytest.approx(0, abs=1e-8)
    y[0, :, 2] = 0.0            # the same angles with a zero velocity: mismatch of 0.5 rad/s on one side
    assert float(consistency_penalty(torch.from_numpy(y), dt, std)) == pytest.approx(0.5 * (0.5 / 0.5) ** 2, rel=1e-4)


def test_training_with_the_consistency_term_makes_predictions_consistent():
    P = sinusoid_trials()
    tr, va = windows(P, frac=(0, 0.8)), windows(P, frac=(0.8, 1), stride=4)
    obs, _ = va.gather(np.arange(0, len(va), 5))
    out = {}
    for w in (0.0, 1.0):
        torch.manual_seed(0)
        m = build_predictor("tcn", "cpu", TIMING, FEATURES, normalizer(P), **TINY["tcn"], consistency=w)
        train_predictor(m, tr, va, TrainConfig(max_steps=80, batch_size=32, lr=3e-3, val_every=40, warmup_steps=5,
                                               seed=0, num_threads=1, ema=0.0), progress=False)
        y = torch.from_numpy(m.predict(obs))
        out[w] = float(consistency_penalty(y, TIMING.dt, m.targ_std[2:]).mean())
    assert out[1.0] < out[0.0]


def test_absolute_head_is_the_papers_output():
    P = sinusoid_trials()
    m = build_predictor("tcn", "cpu", TIMING, FEATURES, normalizer(P), **TINY["tcn"], head="absolute",
                        rel_inputs=False)
    assert m.anchor_head is None and m.n_net_inputs == len(FEATURES)
    o = torch.randn(2, TIMING.obs_steps, len(FEATURES))
    torch.testing.assert_close(m(o), m.residual(o))


def test_relative_angle_inputs():
    P = sinusoid_trials()
    m = build_predictor("lstm", "cpu", TIMING, FEATURES, normalizer(P), **TINY["lstm"])
    o = torch.randn(2, TIMING.obs_steps, len(FEATURES))
    x = m.net_input(o)
    assert x.shape[2] == len(FEATURES) + 2
    torch.testing.assert_close(x[:, :, -2:], o[:, :, :2] - o[:, -1:, :2])
    assert torch.all(x[:, -1, -2:] == 0)


def test_label_and_input_channels_are_distinct():
    labels = set(TARGET_CHANNELS[2:])
    for name, feats in FEATURE_PRESETS.items():
        assert not labels & set(feats), name


def test_x_prediction_one_step_is_the_network_output():
    P = sinusoid_trials()
    m = _fitted("fastfm", P)
    o = torch.randn(3, TIMING.obs_steps, len(FEATURES))
    x = torch.randn(3, TIMING.pred_steps, 4)
    with torch.no_grad():
        c = m.net.encode(m.net_input(o))
        raw = m.net.decode(x, torch.zeros(3), c)
        m.nfe = 1
        torch.testing.assert_close(m.residual(o, x), raw, atol=1e-5, rtol=0)


def test_legacy_checkpoints_load_with_the_absolute_head(tmp_path):
    from exotraj.models.registry import load_predictor, model_payload

    P = sinusoid_trials()
    m = build_predictor("fastfm", "cpu", TIMING, FEATURES, normalizer(P), **TINY["fastfm"], head="absolute",
                        rel_inputs=False, pred="v", traj_gate=False, recent=0, consistency=0.0)
    payload = model_payload(m)
    for k in ("head", "lin_lags", "rel_inputs", "consistency", "pred", "traj_gate", "recent", "temperature"):
        payload["config"].pop(k)
    torch.save(payload, tmp_path / "model.pt")
    m2 = load_predictor(tmp_path)
    assert m2.anchor_head is None and m2.config.pred == "v"
    o = torch.randn(2, TIMING.obs_steps, len(FEATURES))
    torch.testing.assert_close(m2(o), m.eval()(o))


def test_retired_option_at_its_default_still_loads(tmp_path):
    from exotraj.errors import ExotrajError
    from exotraj.models.registry import load_predictor, model_payload

    P = sinusoid_trials()
    m = build_predictor("fastfm", "cpu", TIMING, FEATURES, normalizer(P), **TINY["fastfm"])
    payload = model_payload(m)
    payload["config"]["present"] = False  # written when the option existed, at its default
    torch.save(payload, tmp_path / "model.pt")
    assert load_predictor(tmp_path).config == m.config
    payload["config"]["present"] = True
    torch.save(payload, tmp_path / "model.pt")
    with pytest.raises(ExotrajError, match="no longer has"):
        load_predictor(tmp_path)


def test_anchored_checkpoint_without_loss_weight_loads_as_trained(tmp_path):
    from exotraj.models.registry import load_predictor, model_payload

    P = sinusoid_trials()
    m = build_predictor("tcn", "cpu", TIMING, FEATURES, normalizer(P), **TINY["tcn"])
    assert m.config.loss_weight == "label"
    payload = model_payload(m)
    payload["config"].pop("loss_weight")  # written before the option: trained with equal weights
    torch.save(payload, tmp_path / "model.pt")
    assert load_predictor(tmp_path).config.loss_weight == "step"


@pytest.mark.parametrize("name", ["tcn", "fastfm"])
def test_label_loss_weight_is_the_squared_error_in_label_units(name):
    """``loss_weight="label"``: the head-space loss equals the mean squared error of the
    normalised labels (what validation scores), up to the weights' normalisation."""
    P = sinusoid_trials()
    m = _fitted(name, P, loss_weight="label", consistency=0.0)
    obs, tgt = windows(P, stride=97).gather(np.arange(6))
    o = m.normalize_obs(torch.from_numpy(obs))
    y = m.normalize_target(torch.from_numpy(tgt))
    w = m.loss_weights()
    assert w.shape == (TIMING.pred_steps, 4) and abs(float(w.mean()) - 1) < 1e-5
    raw = (m.anchor_head.scale / m.targ_std).pow(2)
    with torch.no_grad():
        r = m.residual(o, torch.zeros(6, TIMING.pred_steps, 4)) if m.is_flow else m.residual(o)
        got = float(((r - m.to_residual(o, y)).pow(2) * w).mean())
        label_mse = float((m.from_residual(o, r) - y).pow(2).mean())
    assert got == pytest.approx(label_mse / float(raw.mean()), rel=1e-4)
    if not m.is_flow:
        with torch.no_grad():
            loss, _ = m.loss(o, y)
        assert float(loss) == pytest.approx(got, rel=1e-5)
    # "step" weighs every per-step-normalised element alike
    assert build_predictor(name, "cpu", TIMING, FEATURES, m.normalizer, loss_weight="step",
                           **TINY[name]).loss_weights() is None
