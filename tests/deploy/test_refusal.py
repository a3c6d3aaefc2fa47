"""Malformed or mismatched model files are refused, before any loop, with a clear message."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from exotraj.deploy.ort_backend import OnnxPredictor, load_backend
from exotraj.errors import ExotrajError


def _random_onnx(path):
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 250, 10])
    y = helper.make_tensor_value_info("trajectory", TensorProto.FLOAT, ["batch", 250, 10])
    g = helper.make_graph([helper.make_node("Relu", ["obs"], ["trajectory"])], "not_exotraj", [x], [y])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def _retag(src, dst, **changes):
    """A copy of an export with metadata entries changed."""
    import onnx

    m = onnx.load(str(src))
    for p in m.metadata_props:
        if p.key in changes:
            p.value = str(changes[p.key])
    onnx.save(m, str(dst))
    return dst


def test_not_an_exotraj_export(tmp_path):
    p = _random_onnx(tmp_path / "random.onnx")
    with pytest.raises(ExotrajError, match=r"random\.onnx: not an exotraj predictor export"):
        OnnxPredictor(p)


@pytest.mark.parametrize("content", [b"", b"this is not a protobuf \x00\xff" * 20, "truncated"])
def test_corrupt_file(tmp_path, exported, content):
    _, good = exported("lstm", None)
    p = tmp_path / "corrupt.onnx"
    if content == "truncated":
        data = good.read_bytes()
        p.write_bytes(data[: len(data) // 3])
    else:
        p.write_bytes(content)
    with pytest.raises(ExotrajError, match=r"corrupt\.onnx: (not a readable ONNX file|not an exotraj)"):
        OnnxPredictor(p)


def test_missing_file(tmp_path):
    with pytest.raises(ExotrajError, match=r"nope\.onnx: no such ONNX model file"):
        OnnxPredictor(tmp_path / "nope.onnx")


def test_wrong_feature_count(exported):
    model, path = exported("fastfm", 1)
    F = model.n_features
    with pytest.raises(ExotrajError, match=rf"{path.name}: model expects {F} features, the caller provides {F + 2}"):
        OnnxPredictor(path, expect_n_features=F + 2)
    with pytest.raises(ExotrajError, match=rf"model expects {F} features, the caller provides {F - 1}"):
        OnnxPredictor(path, expect_feature_names=model.feature_names[:-1])


def test_wrong_feature_names_or_order(exported):
    model, path = exported("fastfm", 1)
    names = list(model.feature_names)
    swapped = [names[1], names[0], *names[2:]]
    with pytest.raises(ExotrajError, match=r"feature order differs"):
        OnnxPredictor(path, expect_feature_names=swapped)
    other = [*names[:-1], "thigh_l_gyro_x_rad_s"]
    with pytest.raises(ExotrajError, match=rf"feature names differ: the model needs \['{names[-1]}'\]"):
        OnnxPredictor(path, expect_feature_names=other)


def test_wrong_obs_steps_and_timing(exported):
    from exotraj.timing import Timing

    model, path = exported("tcn", None)
    with pytest.raises(ExotrajError, match=rf"{path.name}: model observes T_o = 250 steps, the caller provides "
                                           r"windows of T_o = 100"):
        OnnxPredictor(path, expect_obs_steps=100)
    with pytest.raises(ExotrajError, match=r"T_o = 250 steps.*T_o = 500"):
        OnnxPredictor(path, expect_timing=Timing(obs_steps=500))
    with pytest.raises(ExotrajError, match=r"T_p = 40 steps.*T_p = 50"):
        OnnxPredictor(path, expect_pred_steps=50)
    with pytest.raises(ExotrajError, match=r"dt = 0.005 s.*dt = 0.01 s"):
        OnnxPredictor(path, expect_timing=Timing(dt=0.01))


def test_metadata_contradicting_graph(tmp_path, exported):
    """An export whose metadata was edited to claim another T_o / feature count is refused."""
    model, path = exported("fastfm", 1)
    t = json.loads(__import__("exotraj.deploy.onnx_export", fromlist=["read_metadata"]).read_metadata(path)["timing"])
    bad = _retag(path, tmp_path / "bad_to.onnx", obs_steps=300, timing=json.dumps(dict(t, obs_steps=300)))
    with pytest.raises(ExotrajError, match=r"bad_to\.onnx: graph 'obs' has shape \[None, 250, 10\], but its "
                                           r"metadata says \[batch, 300, 10\]"):
        OnnxPredictor(bad)
    names = json.dumps([*model.feature_names, "extra_channel"])
    bad = _retag(path, tmp_path / "bad_f.onnx", n_features=model.n_features + 1, feature_names=names)
    with pytest.raises(ExotrajError, match=r"bad_f\.onnx: graph 'obs' has shape .* metadata says \[batch, 250, 11\]"):
        OnnxPredictor(bad)
    bad = _retag(path, tmp_path / "bad_n.onnx", n_features=model.n_features + 1)
    with pytest.raises(ExotrajError, match=r"n_features = 11 but lists 10 feature names"):
        OnnxPredictor(bad)
    bad = _retag(path, tmp_path / "newer.onnx", exotraj_format_version=99)
    with pytest.raises(ExotrajError, match=r"format version 99 is newer"):
        OnnxPredictor(bad)


def test_wrong_observation_shape_at_predict(exported):
    model, path = exported("lstm", None)
    onx = OnnxPredictor(path)
    with pytest.raises(ExotrajError, match=r"observation must have shape \[B, 250, 10\].*got \[1, 200, 10\]"):
        onx.predict(np.zeros((1, 200, 10), np.float32))


def test_load_backend(tmp_path, exported, synthetic_windows):
    from exotraj.models.registry import save_predictor

    model, path = exported("fastfm", 1)
    run = tmp_path / "run"
    save_predictor(model, run, {"preprocess": {"features": "kang-1imu"}})
    tb = load_backend(run, "torch")
    assert tb.name == "fastfm" and tb.preprocess == {"features": "kang-1imu"}
    ob = load_backend(run, "onnx")  # exports run/model.onnx, as it is absent
    assert (run / "model.onnx").is_file() and isinstance(ob, OnnxPredictor)
    np.testing.assert_allclose(ob.predict(synthetic_windows[:2]), tb.predict(synthetic_windows[:2]), atol=1e-4)
    assert ob.preprocess == {"features": "kang-1imu"}
    assert isinstance(load_backend(path, "onnx"), OnnxPredictor)
    with pytest.raises(ExotrajError, match=r"model expects 10 features, the caller provides 20"):
        load_backend(run, "onnx", expect_n_features=20)
    with pytest.raises(ExotrajError, match=r"model observes T_o = 250 steps, the caller provides T_o = 50"):
        load_backend(run, "torch", expect_obs_steps=50)
    with pytest.raises(ExotrajError, match=r"torch backend needs a run dir"):
        load_backend(path, "torch")
    with pytest.raises(ExotrajError, match=r"unknown inference backend 'tensorrt'"):
        load_backend(run, "tensorrt")
    # a stale export (older than model.pt) is replaced
    shutil.copy(_random_onnx(tmp_path / "r.onnx"), run / "model.onnx")
    import os

    os.utime(run / "model.onnx", (1, 1))
    assert load_backend(run, "onnx").name == "fastfm"
