"""Outcome analysis (paper Section 6.3): formulas against hand-computed values, signs, errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotraj.errors import ExotrajError
from exotraj.evaluation.outcomes import (
    OutcomeConfig,
    OutcomeError,
    analyze,
    emg_activation,
    metabolic_power,
    outcomes_markdown,
    percent_change,
    trial_outcomes,
)


def test_metabolic_power_hand_computed():
    # (0.278 * 1000 + 0.075 * 850) / 70 = (278 + 63.75) / 70 = 4.882142857 W/kg
    assert metabolic_power(1000.0, 850.0, 70.0) == pytest.approx(341.75 / 70.0, rel=1e-12)
    assert metabolic_power(1000.0, 850.0, 70.0) == pytest.approx(4.882142857, abs=1e-8)
    # Brockway (16.58 W per mL/s O2, 4.51 per mL/s CO2) agrees within 0.6 %
    brockway = (16.58 * 1000 / 60 + 4.51 * 850 / 60) / 70
    assert metabolic_power(1000.0, 850.0, 70.0) == pytest.approx(brockway, rel=6e-3)


def test_emg_rms_hand_computed():
    # windows of 2 samples at 10 Hz (0.2 s): [3, 4] -> sqrt(12.5), [0, 0] -> 0, [1, -1] -> 1
    a = emg_activation(np.array([3.0, 4.0, 0.0, 0.0, 1.0, -1.0, 7.0]), fs=10.0, window_s=0.2, demean=False)
    np.testing.assert_allclose(a, [math.sqrt(12.5), 0.0, 1.0])
    # demeaning removes an offset
    b = emg_activation(np.array([1.0, 3.0, 1.0, 3.0]) , fs=10.0, window_s=0.4, demean=True)
    np.testing.assert_allclose(b, [1.0])


def test_percent_change_sign():
    assert percent_change(80.0, 100.0) == pytest.approx(-20.0)  # reduction is negative
    assert percent_change(110.0, 100.0) == pytest.approx(10.0)
    assert math.isnan(percent_change(1.0, 0.0))


def _trial(path: Path, vo2: float, vco2: float, hr: float, emg_amp_mv: float, duration_s: float = 180.0,
           gas_unit: str = "ml_min", extra: dict | None = None) -> Path:
    """A trial with breath-like gas rows every 2 s, heart rate at 1 Hz, EMG at 100 Hz, one table."""
    t = np.round(np.arange(0.0, duration_s + 1e-9, 0.01), 6)
    df = pd.DataFrame({"time_s": t})
    breath = np.isclose(np.mod(t, 2.0), 0.0, atol=1e-6)
    second = np.isclose(np.mod(t, 1.0), 0.0, atol=1e-6)
    # first 60 s at double gas exchange: must not enter the last-120 s mean
    early = t < duration_s - 120.0 - 1.0
    df[f"vo2_{gas_unit}"] = np.where(breath, np.where(early, 2 * vo2, vo2), np.nan)
    df[f"vco2_{gas_unit}"] = np.where(breath, np.where(early, 2 * vco2, vco2), np.nan)
    df["hr_bpm"] = np.where(second, hr, np.nan)
    # square wave +-amp: RMS = amp exactly in every 0.1 s window (10 samples, 5 + 5)
    df["emg_rf_l_mv"] = emg_amp_mv * np.where((np.arange(len(t)) // 5) % 2 == 0, 1.0, -1.0)
    for k, v in (extra or {}).items():
        df[k] = v
    df.to_csv(path, index=False)
    return path


def test_trial_outcomes_last_window(tmp_path):
    p = _trial(tmp_path / "t.csv", vo2=1000.0, vco2=850.0, hr=100.0, emg_amp_mv=0.05)
    m = trial_outcomes(p, 70.0)
    assert m["metabolic_w_kg"] == pytest.approx(341.75 / 70.0, rel=1e-9)
    assert m["hr_bpm"] == pytest.approx(100.0)
    assert m["emg_rf_l_rms_uv"] == pytest.approx(50.0, rel=1e-6)  # 0.05 mV = 50 uV (demeaned: odd count)
    assert m["emg_rf_l_peak_uv"] == pytest.approx(50.0, rel=1e-6)
    # a window long enough to include the early (doubled) part raises the mean
    m2 = trial_outcomes(p, 70.0, OutcomeConfig(last_s=170.0))
    assert m2["metabolic_w_kg"] > m["metabolic_w_kg"] * 1.1


def test_gas_units_converted(tmp_path):
    p = _trial(tmp_path / "t.csv", vo2=1.0, vco2=0.85, hr=100.0, emg_amp_mv=0.05, gas_unit="l_min")
    assert trial_outcomes(p, 70.0)["metabolic_w_kg"] == pytest.approx(341.75 / 70.0, rel=1e-9)


def _manifest(tmp_path: Path, values: dict) -> Path:
    rows = []
    for (subj, cond), (vo2, hr, emg) in values.items():
        f = _trial(tmp_path / f"{subj}_{cond}.csv", vo2=vo2, vco2=0.85 * vo2, hr=hr, emg_amp_mv=emg)
        rows.append({"subject": subj, "condition": cond, "trial_file": f.name, "body_mass_kg": 70.0,
                     "task": "level"})
    pd.DataFrame(rows).to_csv(tmp_path / "manifest.csv", index=False)
    return tmp_path / "manifest.csv"


def test_analyze_percent_changes(tmp_path):
    man = _manifest(tmp_path, {
        ("S1", "No exo"): (1000.0, 100.0, 0.05), ("S1", "Assist off"): (1100.0, 110.0, 0.06),
        ("S1", "Assist on"): (880.0, 99.0, 0.045),
        ("S2", "no_exo"): (1200.0, 90.0, 0.04), ("S2", "assist_off"): (1200.0, 90.0, 0.04),
        ("S2", "assist_on"): (1080.0, 81.0, 0.03),
    })
    res = analyze(man)
    ch = {(c["metric"], c["condition"], c["reference"]): c for c in res["changes"]}
    met = ch[("metabolic_w_kg", "assist_on", "assist_off")]
    assert met["per_subject_pct"]["S1"] == pytest.approx(100 * (880 - 1100) / 1100)  # -20 %
    assert met["per_subject_pct"]["S2"] == pytest.approx(-10.0)
    assert met["mean_pct"] == pytest.approx(-15.0)
    assert met["sd_pct"] == pytest.approx(np.std([-20.0, -10.0], ddof=1))
    assert met["pct_of_means"] == pytest.approx(100 * ((880 + 1080) - (1100 + 1200)) / (1100 + 1200))
    off = ch[("metabolic_w_kg", "assist_off", "no_exo")]
    assert off["per_subject_pct"]["S1"] == pytest.approx(10.0)  # wearing the exo unpowered costs more
    hr = ch[("hr_bpm", "assist_on", "no_exo")]
    assert hr["per_subject_pct"]["S1"] == pytest.approx(-1.0)
    emg = ch[("emg_rf_l_rms_uv", "assist_on", "assist_off")]
    assert emg["per_subject_pct"]["S2"] == pytest.approx(-25.0)
    md = outcomes_markdown(res)
    assert "Assist on vs Assist off" in md and "-15.0" in md


def test_errors_name_file_and_column(tmp_path):
    p = _trial(tmp_path / "short.csv", 1000.0, 850.0, 100.0, 0.05, duration_s=90.0)
    with pytest.raises(OutcomeError, match=r"short\.csv.*vo2_ml_min.*shorter than the 120 s"):
        trial_outcomes(p, 70.0)
    # wrong unit suffix
    p = _trial(tmp_path / "u.csv", 1000.0, 850.0, 100.0, 0.05, extra={"hr_bpm": 100.0})
    df = pd.read_csv(p).rename(columns={"vo2_ml_min": "vo2_ml_h"})
    df.to_csv(p, index=False)
    with pytest.raises(OutcomeError, match=r"u\.csv.*'vo2_ml_h'.*unknown or missing unit"):
        trial_outcomes(p, 70.0)
    # values in L/min labelled mL/min
    p = _trial(tmp_path / "w.csv", 1.0, 0.85, 100.0, 0.05)
    with pytest.raises(OutcomeError, match=r"w\.csv.*'vo2_ml_min'.*wrong unit.*l_min"):
        trial_outcomes(p, 70.0)
    # missing partner gas
    p = _trial(tmp_path / "g.csv", 1000.0, 850.0, 100.0, 0.05)
    pd.read_csv(p).drop(columns=["vco2_ml_min"]).to_csv(p, index=False)
    with pytest.raises(OutcomeError, match=r"g\.csv.*no VCO2 column"):
        trial_outcomes(p, 70.0)
    # EMG unit
    p = _trial(tmp_path / "e.csv", 1000.0, 850.0, 100.0, 0.05)
    pd.read_csv(p).rename(columns={"emg_rf_l_mv": "emg_rf_l"}).to_csv(p, index=False)
    with pytest.raises(OutcomeError, match=r"e\.csv.*'emg_rf_l'"):
        trial_outcomes(p, 70.0)
    # heart rate in wrong unit
    p = _trial(tmp_path / "h.csv", 1000.0, 850.0, 100.0, 0.05)
    pd.read_csv(p).rename(columns={"hr_bpm": "hr_hz"}).to_csv(p, index=False)
    with pytest.raises(OutcomeError, match=r"h\.csv.*'hr_hz'.*beats per minute"):
        trial_outcomes(p, 70.0)
    # no time column
    pd.DataFrame({"vo2_ml_min": [1.0, 2.0]}).to_csv(tmp_path / "n.csv", index=False)
    with pytest.raises(OutcomeError, match=r"n\.csv.*missing column 'time_s'"):
        trial_outcomes(tmp_path / "n.csv", 70.0)


def test_manifest_errors(tmp_path):
    _trial(tmp_path / "a.csv", 1000.0, 850.0, 100.0, 0.05)
    man = tmp_path / "m.csv"
    pd.DataFrame({"subject": ["S1"], "condition": ["assist_on"], "trial_file": ["a.csv"]}).to_csv(man, index=False)
    with pytest.raises(OutcomeError, match=r"m\.csv.*lacks column.*body_mass_kg"):
        analyze(man)
    pd.DataFrame({"subject": ["S1"], "condition": ["assist_on"], "trial_file": ["a.csv"],
                  "body_mass_kg": [""]}).to_csv(man, index=False)
    with pytest.raises(OutcomeError, match=r"m\.csv row 1 \(subject S1\): body_mass_kg missing"):
        analyze(man)
    pd.DataFrame({"subject": ["S1"], "condition": ["turbo"], "trial_file": ["a.csv"],
                  "body_mass_kg": [70]}).to_csv(man, index=False)
    with pytest.raises(OutcomeError, match=r"unknown condition 'turbo'"):
        analyze(man)
    pd.DataFrame({"subject": ["S1"], "condition": ["on"], "trial_file": ["missing.csv"],
                  "body_mass_kg": [70]}).to_csv(man, index=False)
    with pytest.raises(OutcomeError, match=r"missing\.csv: trial file not found"):
        analyze(man)
    assert issubclass(OutcomeError, ExotrajError)


def test_outcomes_command(tmp_path, capsys):
    import argparse

    from exotraj.commands import report

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    report.register(sub)  # only this module's commands: independent of the others
    parser.format_help()  # help strings render (a bare '%' in them breaks argparse)
    for p in sub.choices.values():
        p.format_help()

    def run(argv):
        args = parser.parse_args(argv)
        return args.func(args)

    man = _manifest(tmp_path, {("S1", "assist_off"): (1100.0, 110.0, 0.06), ("S1", "assist_on"): (880.0, 99.0, 0.045)})
    assert run(["outcomes", "--manifest", str(man), "--json", str(tmp_path / "o.json"),
                "--md", str(tmp_path / "o.md")]) == 0
    assert "-20.0" in capsys.readouterr().out and (tmp_path / "o.json").is_file()
    with pytest.raises(ExotrajError, match="manifest file not found"):
        run(["outcomes", "--manifest", str(tmp_path / "nope.csv")])
