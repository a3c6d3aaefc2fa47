"""Replay of one open-format trial file, and a hips-only model in the loop with no IMU channels."""

from __future__ import annotations

import json

import numpy as np

from exotraj.cli import main
from exotraj.data.channels import HIP_ANGLE, HIP_VELOCITY
from exotraj.data.readers import load_dataset
from exotraj.data.readers.open_format import write_trial
from exotraj.data.trial import Trial
from exotraj.runtime.devices.replay import load_trials


def _hips_only_file(tmp_path):
    """A synthetic trial with the hip channels only (no IMU), written in the open format."""
    t = load_dataset("synthetic", None, ["S01"])[0]
    keep = [HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"]]
    n = 1600
    hips = Trial(subject="P1", name="walk", sample_rate_hz=t.sample_rate_hz,
                 channels={c: np.asarray(t.channels[c][:n]) for c in keep}, activity=t.activity[:n])
    return write_trial(hips, tmp_path / "ds")


def test_replay_reads_an_open_format_file(tmp_path):
    path = _hips_only_file(tmp_path)
    (tr,) = load_trials(path)  # the sidecar tells the format
    assert tr.subject == "P1" and len(tr) == 1600 and not any("imu" in c or "accel" in c for c in tr.channels)
    (tr2,) = load_trials(path, dataset="exotraj")
    np.testing.assert_array_equal(tr2.channels[HIP_ANGLE["l"]], tr.channels[HIP_ANGLE["l"]])


def test_hips_only_model_in_the_loop(tmp_path, capsys):
    run = tmp_path / "lin"
    assert main(["train", "--model", "linear", "--dataset", "synthetic", "--features", "hips-only",
                 "--train-subjects", "S02", "--obs-steps", "50", "--threads", "1", "--no-progress",
                 "--out", str(run)]) == 0
    capsys.readouterr()
    path = _hips_only_file(tmp_path)
    assert main(["run", "--model", str(run), "--device", f"replay:{path}", "--backend", "torch",
                 "--controller", "pd", "--latency", "0.002", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ticks"] == 1600 and s["safety_events"] == []
    assert np.isfinite(s["online_ade"]["combined"])
