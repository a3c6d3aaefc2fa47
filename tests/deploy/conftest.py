"""Fixtures of the deployment tests: tiny instances of every registered predictor, normalised on
real windows, exported once per (model, NFE) and shared by the tests of a session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exotraj.timing import Timing

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
KANG = SHARED / "datasets" / "hipexo-kang"

#: tiny dims of each family (the ``cpu`` preset with overrides): parity does not need size
TINY = {
    "fastfm": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=25),
    "fm": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=25),
    "transformer": dict(d_model=16, n_heads=2, enc_layers=1, dec_layers=1, d_ff=32, patch=25),
    "lstm": dict(hidden=16, layers=1, patch=25, head_hidden=32),
    "tcn": dict(channels=16, levels=2, patch=25, head_hidden=32),
    "linear": dict(lin_lags=20),
}


def _windows(prepared, timing: Timing, n: int) -> np.ndarray:
    from exotraj.data.windows import Segment, WindowSet

    ws = WindowSet(prepared, [Segment(i, 0, len(p)) for i, p in enumerate(prepared)], timing)
    rows = np.unique(np.linspace(0, len(ws) - 1, n).round().astype(np.int64))
    return ws.gather(rows)[0]


@pytest.fixture(scope="package", autouse=True)
def _one_torch_thread():
    """Batch-1 work on 2 (shared) cores: one torch thread is much faster than two; restored after."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def prep_cfg():
    from exotraj.data.preprocess import PreprocessConfig

    return PreprocessConfig()  # kang-1imu features: both datasets carry them


@pytest.fixture(scope="session")
def kang_prepared(prep_cfg):
    if not (KANG / "data").is_dir():
        pytest.skip(f"shared recordings not found at {KANG} (CI provides ../shared beside the clone); "
                    "the synthetic-window parity tests still run")
    from exotraj.data.preprocess import prepare_all
    from exotraj.data.readers import load_dataset

    return prepare_all(load_dataset("hipexo-kang", KANG, ["AB01"]), prep_cfg)


@pytest.fixture(scope="session")
def synthetic_prepared(prep_cfg):
    from exotraj.data.preprocess import prepare_all
    from exotraj.data.readers import load_dataset

    return prepare_all(load_dataset("synthetic", None, ["S01"]), prep_cfg)


@pytest.fixture(scope="session")
def kang_windows(kang_prepared):
    return _windows(kang_prepared, Timing(), 64)


@pytest.fixture(scope="session")
def synthetic_windows(synthetic_prepared):
    return _windows(synthetic_prepared, Timing(), 64)


@pytest.fixture(scope="session")
def normalizer(prep_cfg, synthetic_prepared):
    """Fitted on the real recordings (AB01) when present, else on the synthetic set."""
    from exotraj.data.normalize import Normalizer

    prepared = synthetic_prepared
    if (KANG / "data").is_dir():
        from exotraj.data.preprocess import prepare_all
        from exotraj.data.readers import load_dataset

        prepared = prepare_all(load_dataset("hipexo-kang", KANG, ["AB01"]), prep_cfg)
    return Normalizer.fit([p.features for p in prepared], [p.targets for p in prepared])


def tiny_predictor(name: str, normalizer, feature_names, seed: int = 0, **over):
    import torch

    from exotraj.models.registry import build_predictor

    torch.manual_seed(seed)
    m = build_predictor(name, "cpu", Timing(), feature_names, normalizer, **{**TINY[name], **over})
    # untrained output layers are near zero: perturb every parameter so parity is tested on
    # trajectories of a realistic scale, not on ~0
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        if m.anchor_head is not None:  # a non-trivial linear part and per-step scale, as after fitting
            m.anchor_head.W.normal_(0.0, 0.02)
            m.anchor_head.b.normal_(0.0, 0.05)
            m.anchor_head.scale.uniform_(0.05, 0.5)
    return m.eval()


@pytest.fixture(scope="session")
def exported(tmp_path_factory, normalizer, prep_cfg):
    """``exported(name, nfe) -> (model, path)``, each exported once per session."""
    from exotraj.deploy.onnx_export import export_onnx

    cache: dict = {}
    root = tmp_path_factory.mktemp("onnx")

    def get(name: str, nfe: int | None = None):
        key = (name, nfe)
        if key not in cache:
            m = tiny_predictor(name, normalizer, prep_cfg.feature_names)
            path = root / f"{name}_nfe{nfe}.onnx"
            export_onnx(m, path, nfe=nfe, preprocess=prep_cfg.to_dict())
            cache[key] = (m, path)
        return cache[key]

    return get


@pytest.fixture(scope="session")
def make_tiny():
    """``make_tiny(name, normalizer, feature_names, **config_overrides)``: a perturbed tiny model."""
    return tiny_predictor
