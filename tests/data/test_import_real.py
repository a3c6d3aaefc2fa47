"""The committed maps on the shared recordings (skipped when ../shared is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exotraj.data.channels import ACTIVITY_CODE
from exotraj.data.importer import import_folder, load_map
from exotraj.data.readers import load_dataset

REPO = Path(__file__).resolve().parents[2]
DATASETS = REPO.parent / "shared" / "datasets"
TMECH, TRQ = DATASETS / "tmech-hipexo", DATASETS / "trq-estimation"


def need(path: Path) -> Path:
    if not path.is_dir():
        pytest.skip(f"shared recordings not found at {path} (CI provides ../shared beside the clone)")
    return path


def test_tmech_every_file_accounted_for():
    root = need(TMECH)
    trials, reports = import_folder(root, load_map(REPO / "maps" / "tmech-hipexo.toml"))
    files = [p for p in root.rglob("*") if p.is_file()]
    assert len(reports) == len(files) == 31
    status = [r.status for r in reports]
    assert status.count("imported") == 17
    assert sum(r.reason.startswith("duplicate of") for r in reports) == 6
    assert sum(r.reason.startswith("too short") for r in reports) == 8
    assert sorted({t.subject for t in trials}) == ["Quinn", "Zhimin"]
    assert {t.condition for t in trials} == {"0.75 m/s", "1.25 m/s", "1.75 m/s", "2.00 m/s"}
    for t in trials:
        assert t.sample_rate_hz == 200.0
        run = "Run" in t.name
        assert set(t.activity.tolist()) == {ACTIVITY_CODE["run" if run else "level"]}
        if t.duration_s < 30:
            continue
        for s in "lr":
            # Flexion positive: from the standing posture at the start, the hip flexes (swing)
            # much further than it extends.
            a = np.rad2deg(t.channels[f"hip_flexion_angle_{s}_rad"])
            stand = np.median(a[:200])
            flexion, extension = np.percentile(a, 99) - stand, stand - np.percentile(a, 1)
            assert flexion > 1.5 * extension, (t.key, s, flexion, extension)


def test_trq_map_equals_the_built_in_reader(tmp_path):
    root = need(TRQ)
    trials, reports = import_folder(root, load_map(REPO / "maps" / "trq-estimation.toml"))
    assert all(r.status == "imported" for r in reports) and len(reports) == 7
    ref = {t.key: t for t in load_dataset("trq-estimation", root)}
    got = {t.key: t for t in trials}
    assert sorted(got) == sorted(ref)
    for k, t in got.items():
        r = ref[k]
        assert (t.condition, t.sample_rate_hz, len(t)) == (r.condition, r.sample_rate_hz, len(r))
        assert sorted(t.channels) == sorted(r.channels)
        for c in r.channels:
            assert np.array_equal(t.channels[c], r.channels[c]), (k, c)
        assert np.array_equal(t.activity, r.activity)
