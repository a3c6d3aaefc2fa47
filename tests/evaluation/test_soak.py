"""The soak run, 60 s: the same schedule as the 30-minute soak (docs/results/soak.md), one cycle
of every fault kind with its start times scaled into a minute, over CAN in real time (three
processes: motor-sim, run, the IMU link by tcp-sim)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("can", reason="python-can not installed (pip install 'exotraj[can]')")

REC = Path(__file__).resolve().parents[2].parent / "shared/datasets/hipexo-kang/data/AB01/CCW_ZI_1.npy.gz"


@pytest.mark.slow
@pytest.mark.skipif(not REC.exists(), reason=f"recording {REC} not present")
def test_soak_60s_every_fault_kind_handled(tmp_path):
    exe = Path(sys.executable).parent / "exotraj"
    exe = [str(exe)] if exe.exists() else [sys.executable, "-m", "exotraj.cli"]
    out = tmp_path / "soak"
    # one cycle of the soak schedule (first at 60 s, one every 90 s) scaled by 0.06: a fault every
    # 5.4 s. The re-arm limit is per minute, so this minute may hold the five transient kinds'
    # re-arms plus any the loaded test machine causes itself: it is raised with the density. The
    # operator re-arms 1 s after a latching fault (not 3 s): well before the next fault, 5.4 s on.
    p = subprocess.run([*exe, "soak", "--model", "fake:extrapolate", "--replay", str(REC), "--duration", "60",
                        "--cycles", "1", "--scale", "0.06", "--rearm-after", "1", "--out", str(out),
                        "--json", str(out / "report.json"),
                        "--", "--max-rearms-per-minute", "30"], capture_output=True, text=True, timeout=240)
    assert (out / "report.json").exists(), p.stderr[-3000:]
    r = json.loads((out / "report.json").read_text())
    assert r["faults_injected"] == 10
    for kind, b in r["by_kind"].items():
        assert b["injected"] == 1 and b["detected"] == 1, (kind, b, r["faults"])
    for f in r["faults"]:
        if f["expected_class"] is None:
            continue
        d = f["detected"]
        assert f["faded_in_time"], f  # torque at zero within fade_s (100 ms) of the report
        assert d["class"] == f["expected_class"], f
        # transient kinds clear by themselves, latching kinds by the operator's re-arm; a transient
        # one may wait for the operator only if further reports (a loaded host's late replies)
        # kept its cause from being absent for clear_s until a later latching fault's re-arm
        if d["class"] == "latching":
            assert d["cleared_by"] == "operator", f
        elif d["cleared_by"] != "auto":
            reports = r["other_faults_during_injected"] + r["unmatched_faults"] + [
                g["detected"] for g in r["faults"] if g["detected"]]
            others = [e for e in reports if d["tick"] < e["tick"] < d["cleared_tick"]]
            assert d["cleared_by"] == "operator" and others, (f, r["unmatched_faults"])
    assert r["by_kind"]["wrong_length"]["ignored"] and r["by_kind"]["unknown_id"]["ignored"]
    assert r["torque"]["ticks_over_limit"] == 0 and r["torque"]["non_finite"] == 0
    assert r["torque"]["ticks_logged"] == r["ticks"] >= 11900
    assert all(v == 0 for v in r["ticks_lost"].values()), r["topics"]
    assert r["resident_memory_mb"]["start"] and r["resident_memory_mb"]["end"]
    assert p.returncode == 0 and r["passed"], p.stderr[-2000:]
