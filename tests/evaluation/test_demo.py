"""The demo's whole chain on a tiny budget: data -> train -> evaluate -> torque -> loop."""

import json

import numpy as np


def test_demo_chain_runs_and_reports(tmp_path, capsys):
    from exotraj.evaluation.demo import run_demo

    res = run_demo(tmp_path, fresh=True, train_minutes=0.05, replay_trials=1)
    out = capsys.readouterr().out
    assert "SYNTHETIC" in out  # says what the data is
    saved = json.loads((tmp_path / "demo.json").read_text())
    assert saved["runtime"]["ticks"] > 1000
    assert saved["runtime"]["max_abs_torque_nm"] <= 15.0
    assert np.isfinite(saved["predictor"]["ade"]["combined"]["40"])
    assert (tmp_path / "fastfm" / "model.pt").exists() and (tmp_path / "demo_run.png").stat().st_size > 1000
    # A second run reuses the trained model instead of training again.
    run_demo(tmp_path, fresh=False, train_minutes=0.05, replay_trials=1)
    assert "reusing the model" in capsys.readouterr().out
