import numpy as np
import pytest
import torch

from exotraj.errors import ConfigError, ExotrajError
from exotraj.models.registry import PREDICTORS, build_predictor, load_predictor, save_predictor
from exotraj.models.train import TrainConfig, seed_everything, train_predictor, validation_loss, val_rows

from helpers import FEATURES, TIMING, TINY, normalizer, sinusoid_trials, windows

NAMES = list(PREDICTORS)


def make(name, seed=0, P=None):
    seed_everything(seed)
    P = P or sinusoid_trials()
    return build_predictor(name, "cpu", TIMING, FEATURES, normalizer(P), **TINY[name])


def test_registry_names():
    assert set(PREDICTORS) == {"fastfm", "fm", "lstm", "tcn", "transformer", "linear"}
    assert PREDICTORS["fastfm"].is_flow and PREDICTORS["fm"].is_flow and not PREDICTORS["lstm"].is_flow


@pytest.mark.parametrize("name", NAMES)
def test_shapes(name):
    m = make(name).eval()
    obs = np.random.default_rng(0).standard_normal((3, TIMING.obs_steps, len(FEATURES))).astype(np.float32)
    assert m(torch.from_numpy(obs)).shape == (3, TIMING.pred_steps, 4)
    assert m.predict(obs).shape == (3, TIMING.pred_steps, 4)
    assert m.predict(obs[0]).shape == (1, TIMING.pred_steps, 4)
    g = torch.Generator().manual_seed(0)
    ks = m.predict(obs, k=5, noise="sample", nfe=2, generator=g)
    assert ks.shape == (3, 5, TIMING.pred_steps, 4)
    if m.is_flow:
        assert ks.std(axis=1).mean() > 0          # sampled noise gives different trajectories
    else:
        assert np.allclose(ks.std(axis=1), 0, atol=1e-5)
    with pytest.raises(ExotrajError):
        m.predict(obs[:, :5])
    with pytest.raises(ConfigError):
        m.predict(obs, noise="bogus")


@pytest.mark.parametrize("name", NAMES)
def test_save_load_roundtrip_exact(name, tmp_path):
    m = make(name)
    m.nfe = 2
    save_predictor(m, tmp_path, {"preprocess": {"features": "kang-1imu"}, "note": 1})
    m2 = load_predictor(tmp_path)
    assert type(m2) is type(m) and m2.config == m.config and m2.timing == m.timing and m2.nfe == 2
    assert m2.feature_names == m.feature_names
    for (k, a), (k2, b) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    obs = np.random.default_rng(1).standard_normal((4, TIMING.obs_steps, len(FEATURES))).astype(np.float32)
    assert np.array_equal(m.predict(obs), m2.predict(obs))
    np.testing.assert_array_equal(m2.normalizer.feat_mean, m.normalizer.feat_mean)


def test_load_errors(tmp_path):
    with pytest.raises(ExotrajError, match="no saved model"):
        load_predictor(tmp_path / "nothing")
    (tmp_path / "model.pt").write_bytes(b"garbage")
    with pytest.raises(ExotrajError, match="not a readable"):
        load_predictor(tmp_path)
    torch.save({"hello": 1}, tmp_path / "model.pt")
    with pytest.raises(ExotrajError, match="not an exotraj"):
        load_predictor(tmp_path)


def test_config_validation():
    with pytest.raises(ConfigError):
        build_predictor("fastfm", "cpu", TIMING, FEATURES, t_in="middle")
    with pytest.raises(ConfigError):
        build_predictor("fm", "cpu", TIMING, FEATURES, alpha=1.0)
    with pytest.raises(ConfigError):
        build_predictor("lstm", "cpu", TIMING, FEATURES, bogus=3)
    with pytest.raises(ConfigError):
        build_predictor("nope", "cpu", TIMING, FEATURES)
    with pytest.raises(ConfigError):
        build_predictor("tcn", "huge", TIMING, FEATURES)


def test_paper_preset_size():
    from exotraj.timing import Timing

    m = build_predictor("fastfm", "paper", Timing(), FEATURES)
    assert 5e6 < m.n_parameters() < 8e6
    assert m.config.t_in == "encoder" and m.config.patch == 1


@pytest.mark.parametrize("name", NAMES)
def test_deterministic_under_seed(name):
    P = sinusoid_trials()
    ws = windows(P)
    cfg = TrainConfig(max_steps=3, batch_size=8, val_every=3, warmup_steps=1, seed=5, num_threads=1)
    outs = []
    for _ in range(2):
        m = make(name, seed=5, P=P)
        train_predictor(m, ws, None, cfg, progress=False)
        outs.append({k: v.clone() for k, v in m.state_dict().items()})
    for k in outs[0]:
        assert torch.equal(outs[0][k], outs[1][k]), k


@pytest.mark.parametrize("name", NAMES)
def test_learns_small_task(name):
    P = sinusoid_trials()
    train_ws, val_ws = windows(P, frac=(0.0, 0.8)), windows(P, frac=(0.8, 1.0), stride=4)
    m = make(name, P=P)
    rows = val_rows(val_ws, 256)
    before = validation_loss(m, val_ws, rows, "cpu")
    # predict-the-mean baseline in normalised label space: the variance of the normalised targets
    _, tgt = val_ws.gather(rows)
    yn = (tgt - m.targ_mean.numpy()) / m.targ_std.numpy()
    baseline = float(((yn - yn.mean((0, 1))) ** 2).mean())
    cfg = TrainConfig(max_steps=150, batch_size=32, lr=3e-3, val_every=50, warmup_steps=10, seed=0, num_threads=1)
    s = train_predictor(m, train_ws, val_ws, cfg, progress=False)
    after = validation_loss(m, val_ws, rows, "cpu")
    assert after < 0.3 * baseline, (name, before, after, baseline)
    assert s["best_val"] == pytest.approx(after, rel=1e-5)


def test_trajectory_patch_tokens():
    m = build_predictor("fastfm", "cpu", TIMING, FEATURES, **{**TINY["fastfm"], "traj_patch": 4, "decoder": "transformer"})
    assert m.net.dec_pos.shape[1] == TIMING.pred_steps // 4
    obs = torch.randn(2, TIMING.obs_steps, len(FEATURES))
    assert m(obs).shape == (2, TIMING.pred_steps, 4)
    loss, _ = m.loss(obs, torch.randn(2, TIMING.pred_steps, 4))
    loss.backward()
    with pytest.raises(ConfigError):
        build_predictor("fastfm", "cpu", TIMING, FEATURES, **{**TINY["fastfm"], "traj_patch": 3, "decoder": "transformer"})


def test_t_in_encoder_variant_recomputes_encoder():
    m = make("fastfm")
    m2 = build_predictor("fastfm", "cpu", TIMING, FEATURES, **{**TINY["fastfm"], "t_in": "encoder", "nfe": 3})
    calls = {"n": 0}
    orig = m2.net.encode

    def counting(*a, **k):
        calls["n"] += 1
        return orig(*a, **k)

    m2.net.encode = counting
    m2(torch.randn(2, TIMING.obs_steps, len(FEATURES)))
    assert calls["n"] == 3                      # once per Euler step
    m.nfe = 3
    enc = m.net.encode
    cnt = {"n": 0}
    m.net.encode = lambda *a, **k: (cnt.__setitem__("n", cnt["n"] + 1), enc(*a, **k))[1]
    m(torch.randn(2, TIMING.obs_steps, len(FEATURES)))
    assert cnt["n"] == 1                        # t in the decoder: encode once per prediction
