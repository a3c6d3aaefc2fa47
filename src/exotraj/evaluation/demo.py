"""The demo: data pipeline -> (train a small model) -> torque -> loop, on synthetic gait."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exotraj.data.preprocess import PreprocessConfig, prepare_all
from exotraj.data.readers import load_dataset
from exotraj.data.splits import make_split
from exotraj.data.summary import summarize
from exotraj.data.windows import WindowSet
from exotraj.timing import Timing


def banner(text: str) -> None:
    print(f"\n== {text}")


def run_demo(out: Path, fresh: bool = False) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    timing = Timing()
    banner("data: built-in SYNTHETIC gait (generated, not human recordings)")
    trials = load_dataset("synthetic")
    s = summarize(trials)
    print(f"{len(s['subjects'])} synthetic subjects, {s['trials']} trials, {s['minutes']:.1f} min at "
          f"{s['sample_rate_hz']} Hz; activities: " + ", ".join(f"{k} {v:.0%}" for k, v in s["activities"].items()))
    prepared = prepare_all(trials, PreprocessConfig())
    subjects = s["subjects"]
    split = make_split(prepared, subjects[:-2], subjects[-2:])
    sets = {"train": WindowSet(prepared, split.train, timing),
            "val": WindowSet(prepared, split.val, timing),
            **{k: WindowSet(prepared, v, timing) for k, v in split.test.items()}}
    print("windows (T_o={}, T_p={}, stride 1): ".format(timing.obs_steps, timing.pred_steps)
          + ", ".join(f"{k} {len(v)}" for k, v in sets.items()))
    obs, tgt = sets["train"].gather(np.arange(0, len(sets["train"]), max(1, len(sets["train"]) // 8)))
    print(f"batch: observation {obs.shape}, target {tgt.shape}")
    return {"summary": s, "windows": {k: len(v) for k, v in sets.items()}}
