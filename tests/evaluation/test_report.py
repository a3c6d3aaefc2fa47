"""``exotraj report``: steps run as subprocesses, cached as JSON, skipped on resume, rerun by --force."""

import json

import numpy as np

import pytest

from exotraj.errors import ConfigError
from exotraj.evaluation.report import ReportConfig, Step, run_report, steps


def _bench_step():
    return Step("bench", ["bench", "mpc", "--dataset", "synthetic", "--subjects", "S05", "--max-steps", "60", "--warmup", "5", "--json"],
                "bench.json", stdout_json=True, section="MPC bench")


def test_report_caches_resumes_and_forces(tmp_path):
    cfg = ReportConfig(out=tmp_path, budget="tiny", train_subjects=["S01", "S02", "S03", "S04"],
                       test_subjects=["S05", "S06"])
    logs = []
    assert run_report(cfg, figures=False, step_list=[_bench_step()], log=logs.append) == 0
    first = json.loads((tmp_path / "bench.json").read_text())
    assert "fast" in first and any("running" in m for m in logs)
    readme = (tmp_path / "README.md").read_text()
    assert "exotraj bench mpc --dataset synthetic" in readme and "## MPC bench" in readme and "tiny" in readme
    state = json.loads((tmp_path / "report_state.json").read_text())
    assert state["bench"]["status"] == "ok"
    mtime = (tmp_path / "bench.json").stat().st_mtime_ns

    logs.clear()  # resume: the cached step is skipped
    assert run_report(cfg, figures=False, step_list=[_bench_step()], log=logs.append) == 0
    assert any("cached" in m for m in logs) and not any("running" in m for m in logs)
    assert (tmp_path / "bench.json").stat().st_mtime_ns == mtime

    logs.clear()  # --force reruns
    assert run_report(cfg, figures=False, force=True, step_list=[_bench_step()], log=logs.append) == 0
    assert any("running" in m for m in logs) and (tmp_path / "bench.json").stat().st_mtime_ns != mtime


def test_failed_step_is_reported_and_others_continue(tmp_path):
    cfg = ReportConfig(out=tmp_path, budget="tiny", train_subjects=["S01"], test_subjects=["S02"])
    bad = Step("bad", ["bench", "mpc", "--dataset", "no-such-reader", "--json"], "bad.json", stdout_json=True)
    logs = []
    assert run_report(cfg, figures=False, step_list=[bad, _bench_step()], log=logs.append) == 1
    assert (tmp_path / "bench.json").exists() and not (tmp_path / "bad.json").exists()
    assert "Not available" in (tmp_path / "README.md").read_text()


def test_step_list_and_only(tmp_path):
    cfg = ReportConfig(out=tmp_path, budget="tiny", train_subjects=["S01", "S02"], test_subjects=["S05", "S06"])
    names = [s.name for s in steps(cfg, ["S01", "S02"], ["S05", "S06"])]
    for n in ("compare", "control", "cosim", "ablation_horizon", "ablation_alpha", "ablation_usage_steps",
              "ablation_uv_ratio", "ablation_obs_steps", "ablation_nfe", "control_bench_mpc", "bench_predictor"):
        assert n in names
    with pytest.raises(ConfigError):
        run_report(cfg, only=["nope"], figures=False)
    logs = []
    assert run_report(cfg, list_only=True, log=logs.append) == 0
    assert any(m.startswith("ablation_usage_steps: exotraj ablate usage-steps") for m in logs)


def test_import_of_a_finished_result(tmp_path):
    src = tmp_path / "elsewhere.json"
    src.write_text(json.dumps({"fast": {}, "speedup": 3.0}))
    out = tmp_path / "rep"
    cfg = ReportConfig(out=out, budget="tiny", train_subjects=["S01"], test_subjects=["S02"])
    step = Step(**{**_bench_step().__dict__, "imports": (str(src),)})
    logs = []
    assert run_report(cfg, figures=False, step_list=[step], log=logs.append) == 0
    assert any("imported" in m for m in logs) and json.loads((out / "bench.json").read_text())["speedup"] == 3.0


def test_torque_phase_figure_from_control_json(tmp_path):
    from exotraj.evaluation.figures import make_figures

    n = 101
    prof = {"profile_mean": list(np.sin(np.linspace(0, 6.3, n))), "profile_std": [0.1] * n}
    (tmp_path / "control.json").write_text(json.dumps({"mpc": prof, "pd": prof, "angle_profile_mean": [0.0] * n,
                                                       "meta": {"trials": ["a/b"]}}))
    cfg = ReportConfig(out=tmp_path, budget="tiny", train_subjects=["S01"], test_subjects=["S02"])
    info = make_figures(cfg, ["S01"], ["S02"], log=lambda *a: None)
    assert [f["file"] for f in info["figures"]] == ["fig_torque_vs_phase.png"]
    assert (tmp_path / "fig_torque_vs_phase.png").stat().st_size > 1000
