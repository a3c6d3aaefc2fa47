"""PyTorch vs ONNX Runtime parity (within 1e-4, physical units) for every registered predictor,
on real windows of the shared recordings and on synthetic windows; metadata round-trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from exotraj.deploy.onnx_export import PARITY_TOL, read_metadata, verify_onnx
from exotraj.deploy.ort_backend import OnnxPredictor
from exotraj.models.registry import PREDICTORS

FLOWS = [n for n, c in PREDICTORS.items() if c.is_flow]
CASES = [(n, nfe) for n, c in PREDICTORS.items() for nfe in ((1, 3) if c.is_flow else (None,))]
IDS = [f"{n}-nfe{nfe or 1}" for n, nfe in CASES]


def test_every_registered_predictor_is_covered():
    assert {n for n, _ in CASES} == set(PREDICTORS)


def _noise(model, n, seed=1):
    return np.random.default_rng(seed).standard_normal((n, model.pred_steps, 4)).astype(np.float32)


@pytest.mark.parametrize("name,nfe", CASES, ids=IDS)
def test_parity_real_windows(exported, kang_windows, name, nfe):
    model, path = exported(name, nfe)
    res = verify_onnx(model, path, kang_windows)
    assert res["ok"] and res["max_abs_diff"] <= PARITY_TOL and res["n_windows"] == len(kang_windows)
    assert res["nfe"] == (nfe or 1)
    if model.is_flow:  # random noise inputs too
        res = verify_onnx(model, path, kang_windows, noise=_noise(model, len(kang_windows)))
        assert res["ok"] and res["noise"] == "given"


@pytest.mark.parametrize("name,nfe", CASES, ids=IDS)
def test_parity_synthetic_windows(exported, synthetic_windows, name, nfe):
    model, path = exported(name, nfe)
    res = verify_onnx(model, path, synthetic_windows)
    assert res["max_abs_diff"] <= PARITY_TOL
    # the check is not vacuous: outputs are trajectories of a real scale
    y = OnnxPredictor(path).predict(synthetic_windows[:8])
    assert np.abs(y).max() > 1e-2
    if model.is_flow:
        z = _noise(model, len(synthetic_windows), seed=2)
        assert verify_onnx(model, path, synthetic_windows, noise=z)["max_abs_diff"] <= PARITY_TOL
        # and the noise input is used
        onx = OnnxPredictor(path)
        assert np.abs(onx.run_raw(synthetic_windows[:4], z[:4]) - onx.run_raw(synthetic_windows[:4])).max() > 1e-3


def test_verify_raises_on_mismatch(exported, synthetic_windows):
    from exotraj.errors import ExotrajError

    model, path = exported("fastfm", 1)
    with torch_params_shifted(model):
        with pytest.raises(ExotrajError, match=r"differ by .* above the tolerance"):
            verify_onnx(model, path, synthetic_windows[:8])


class torch_params_shifted:
    def __init__(self, model):
        self.model = model

    def __enter__(self):
        import torch

        with torch.no_grad():
            self._last().bias.add_(1.0)

    def __exit__(self, *a):
        import torch

        with torch.no_grad():
            self._last().bias.sub_(1.0)

    def _last(self):
        """The network's output layer (transformer decoder or field MLP)."""
        net = self.model.net
        return net.out if net.out is not None else net.mlp_head[-1]


@pytest.mark.parametrize("name", FLOWS)
def test_batch1_path_and_batches_agree(exported, synthetic_windows, name):
    """The pre-bound batch-1 path (iobinding, batch fixed to 1) and the any-batch session agree,
    call after call (the batch-1 output buffer is reused)."""
    model, path = exported(name, 3)
    w = synthetic_windows[:5]
    fast = OnnxPredictor(path)
    plain = OnnxPredictor(path, use_iobinding=False, batch1_override=False, intra_op_threads=2)
    batched = fast.predict(w)
    ones = [fast.predict(w[i]) for i in range(5)]
    assert all(o.shape == (1, model.pred_steps, 4) for o in ones)
    np.testing.assert_allclose(np.concatenate(ones), batched, atol=1e-5)
    np.testing.assert_allclose(np.concatenate([plain.predict(w[i]) for i in range(5)]), batched, atol=1e-5)
    np.testing.assert_allclose(batched, model.predict(w, nfe=3, noise="zero"), atol=PARITY_TOL)


def test_sampled_predictions_match_torch(exported, synthetic_windows):
    import torch

    model, path = exported("fastfm", 1)
    onx = OnnxPredictor(path)
    w = synthetic_windows[:3]
    a = onx.predict(w, noise="sample", k=4, generator=torch.Generator().manual_seed(5))
    b = model.predict(w, noise="sample", k=4, generator=torch.Generator().manual_seed(5))
    assert a.shape == b.shape == (3, 4, model.pred_steps, 4)
    np.testing.assert_allclose(a, b, atol=PARITY_TOL)
    assert np.abs(a[:, 0] - a[:, 1]).max() > 1e-4  # different draws differ
    r = onx.predict(w, noise="sample", generator=np.random.default_rng(0))
    assert r.shape == (3, model.pred_steps, 4)


@pytest.mark.parametrize("name,nfe", [("fastfm", 3), ("lstm", None)])
def test_metadata_round_trip(exported, prep_cfg, name, nfe):
    import onnx

    import exotraj

    model, path = exported(name, nfe)
    meta = read_metadata(path)
    assert meta["exotraj_format"] == "exotraj-predictor-onnx"
    assert meta["exotraj_version"] == exotraj.__version__
    assert meta["model"] == name and meta["preset"] == "cpu"
    assert int(meta["nfe"]) == (nfe or 1)
    assert json.loads(meta["feature_names"]) == list(model.feature_names)
    assert int(meta["obs_steps"]) == model.obs_steps and int(meta["pred_steps"]) == model.pred_steps
    assert float(meta["dt"]) == model.timing.dt
    assert json.loads(meta["config"]) == model.config.to_dict()
    assert json.loads(meta["timing"]) == model.timing.to_dict()
    assert json.loads(meta["preprocess"]) == prep_cfg.to_dict()
    proto = onnx.load(str(path))
    assert int(meta["opset"]) == 17 == next(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx"))
    assert [i.name for i in proto.graph.input] == (["obs", "noise"] if model.is_flow else ["obs"])
    assert proto.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"  # dynamic batch
    onx = OnnxPredictor(path, expect_feature_names=model.feature_names, expect_timing=model.timing)
    assert onx.timing == model.timing and onx.feature_names == model.feature_names
    assert onx.name == name and onx.nfe == (nfe or 1) and onx.is_flow == model.is_flow
    assert onx.config == model.config.to_dict() and onx.preprocess == prep_cfg.to_dict()


def test_nfe_is_fixed_at_export(exported, synthetic_windows):
    from exotraj.errors import ConfigError, ExotrajError

    model, path = exported("fm", 3)
    onx = OnnxPredictor(path)
    onx.predict(synthetic_windows[:1], nfe=3)
    with pytest.raises(ExotrajError, match=r"exported with nfe = 3 .*--nfe 10"):
        onx.predict(synthetic_windows[:1], nfe=10)
    lstm, _ = exported("lstm", None)
    from exotraj.deploy.onnx_export import export_onnx

    with pytest.raises(ConfigError, match="regressor"):
        export_onnx(lstm, path.parent / "never.onnx", nfe=3)


@pytest.mark.parametrize("over", [dict(encoder="transformer", decoder="transformer", traj_patch=4),
                                  dict(head="absolute", rel_inputs=False, pred="v", traj_gate=False, recent=0,
                                       encoder="transformer", decoder="transformer")],
                         ids=["transformer-decoder", "paper-formulation"])
def test_parity_flow_variants(tmp_path, normalizer, prep_cfg, synthetic_windows, make_tiny, over):
    """The flow network's other encoder/decoder and the paper's formulation export too."""
    from exotraj.deploy.onnx_export import export_onnx

    m = make_tiny("fastfm", normalizer, prep_cfg.feature_names, **over)
    path = tmp_path / "m.onnx"
    export_onnx(m, path, nfe=2, preprocess=prep_cfg.to_dict())
    z = _noise(m, len(synthetic_windows), seed=3)
    assert verify_onnx(m, path, synthetic_windows, noise=z)["max_abs_diff"] <= PARITY_TOL
