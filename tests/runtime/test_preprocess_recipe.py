"""The loop reads the pre-processing saved with the model, and refuses a model without one."""

import pytest

from exotraj.data.channels import FEATURE_PRESETS
from exotraj.errors import ExotrajError


def test_model_without_its_recipe_is_refused(tmp_path):
    from exotraj.models.registry import build_predictor, save_predictor
    from exotraj.runtime.inference import make_inference_backend, preprocess_of

    model = build_predictor("linear", "cpu", feature_names=FEATURE_PRESETS["hips-only"])
    with pytest.raises(ExotrajError, match="no pre-processing recipe"):
        preprocess_of(model)
    save_predictor(model, tmp_path / "bare")  # saved without a recipe
    with pytest.raises(ExotrajError, match="no pre-processing recipe"):
        preprocess_of(make_inference_backend(str(tmp_path / "bare"), "torch"))
    save_predictor(model, tmp_path / "ok", {"preprocess": {"features": "hips-only", "calibration_s": 2.0}})
    pre = preprocess_of(make_inference_backend(str(tmp_path / "ok"), "torch"))
    assert pre.features == "hips-only" and pre.calibration_s == 2.0
