"""exotraj sweep: the search space file, a tiny sweep and its results, pruning, the test-subject
refusal, and several worker processes on one study (SQLite, PostgreSQL)."""

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest

from exotraj.errors import ConfigError
from exotraj.evaluation.sweep_space import load_space, parse_space

optuna = pytest.importorskip("optuna", reason="Optuna is not installed (pip install -e '.[sweep]')")

from exotraj.evaluation.sweep import SweepConfig, run_sweep  # noqa: E402

DATA = dict(dataset="synthetic", train_subjects=("S01", "S02"), val_subjects=("S03",), obs_steps=50, threads=1,
            max_windows=100)
TINY_FM = {"d_model": 16, "n_heads": 2, "enc_layers": 1, "dec_layers": 1, "d_ff": 32, "head_hidden": 32}
LIN_SPACE = {"set": {"lin_lags": {"kind": "int", "low": 4, "high": 40}}}


# -- the space file -------------------------------------------------------------------------------
def test_space_parsing(tmp_path):
    s = parse_space({"lr": {"kind": "log-float", "low": 1e-4, "high": 1e-2},
                     "batch_size": {"kind": "categorical", "choices": [32, 64]},
                     "offset-aug": {"kind": "float", "low": 0.0, "high": 0.1, "step": 0.05},
                     "set": {"alpha": {"kind": "float", "low": 0.5, "high": 3.0},
                             "loss_weight": {"kind": "categorical", "choices": ["label", "step"]}}}, "fastfm")
    assert [p.name for p in s.params] == ["lr", "batch-size", "offset-aug", "set.alpha", "set.loss_weight"]
    assert [(p.target, p.key) for p in s.params][:2] == [("train", "lr"), ("train", "batch_size")]
    train, model = s.split({"lr": 1e-3, "batch-size": 64, "set.alpha": 2.0})
    assert train == {"lr": 1e-3, "batch_size": 64} and model == {"alpha": 2.0}
    # the committed example reads
    ex = load_space(Path(__file__).parents[2] / "configs" / "sweep_fastfm.toml", "fastfm")
    assert {"lr", "set.alpha", "set.t_loc", "offset-aug", "ema"} <= {p.name for p in ex.params}


@pytest.mark.parametrize("space, msg", [
    ({"lr": {"kind": "gauss", "low": 1, "high": 2}}, "[lr]: kind must be one of"),
    ({"learning-rate": {"kind": "float", "low": 0.1, "high": 1}}, "'learning-rate' is not a searchable"),
    ({"max-steps": {"kind": "int", "low": 1, "high": 2}}, "trial budget, set by the sweep's --max-steps"),
    ({"set": {"alpah": {"kind": "float", "low": 0.1, "high": 1}}}, "'alpah' is not a fastfm config key"),
    ({"lr": {"kind": "float", "low": 0.01, "high": 0.001}}, "low (0.01) must be < high"),
    ({"lr": {"kind": "log-float", "low": 0.0, "high": 0.1}}, "log-float range must be positive"),
    ({"lr": {"kind": "float", "low": 0.1}}, "high is missing"),
    ({"lr": {"kind": "float", "low": 0.1, "high": 1, "choices": [1]}}, "unknown key(s) ['choices']"),
    ({"lr": 0.001}, "[lr]: expected a table"),
    ({"batch-size": {"kind": "float", "low": 8, "high": 64}}, "kind must be 'int' or 'categorical'"),
    ({"set": {"loss_weight": {"kind": "categorical", "choices": ["label", 3]}}}, "choices [3] are not"),
    ({"set": {"loss_weight": {"kind": "categorical", "choices": ["label", "time"]}}}, "value 'time' is refused"),
    ({"ema": {"kind": "float", "low": 0.9, "high": 1.5}}, "[ema]: value 1.5 is refused"),
    ({"set": {"d_model": {"kind": "int", "low": 16, "high": 32}}}, "both searched and fixed"),
])
def test_space_errors_name_the_key(space, msg):
    with pytest.raises(ConfigError) as e:
        parse_space(space, "fastfm", fixed={"d_model": 16})
    assert msg in str(e.value)


def test_space_file_errors(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[lr\nkind = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_space(f, "fastfm")
    with pytest.raises(ConfigError, match="not found"):
        load_space(tmp_path / "none.toml", "fastfm")
    with pytest.raises(ConfigError, match="names no parameter"):
        parse_space({}, "fastfm")


# -- sweeps ---------------------------------------------------------------------------------------
def test_test_subject_refused_as_objective(tmp_path):
    space = parse_space(LIN_SPACE, "linear")
    with pytest.raises(ConfigError, match=r"validation subject\(s\) \['S03'\] are test subjects"):
        SweepConfig(model="linear", space=space, out=str(tmp_path), trials=1,
                    **dict(DATA, test_subjects=("S03", "S04")))
    with pytest.raises(ConfigError, match="both training and validation"):
        SweepConfig(model="linear", space=space, out=str(tmp_path), trials=1, **dict(DATA, val_subjects=("S02",)))
    with pytest.raises(ConfigError, match="give a budget"):
        run_sweep(SweepConfig(model="linear", space=space, out=str(tmp_path), **DATA))
    from exotraj.cli import main

    sp = tmp_path / "s.toml"
    sp.write_text('[set.lin_lags]\nkind = "int"\nlow = 4\nhigh = 8\n')
    assert main(["sweep", "--space", str(sp), "--model", "linear", "--dataset", "synthetic", "--train-subjects",
                 "S01", "--val-subjects", "S02", "--test-subjects", "S02,S03", "--trials", "1",
                 "--out", str(tmp_path / "o")]) == 2


def test_tiny_sweep_json_and_best_config(tmp_path, capsys):
    from exotraj.cli import main

    sp, js = tmp_path / "s.toml", tmp_path / "res.json"
    sp.write_text('[set.lin_lags]\nkind = "int"\nlow = 4\nhigh = 40\n')
    out = tmp_path / "sweep"
    assert main(["sweep", "--space", str(sp), "--model", "linear", "--dataset", "synthetic", "--train-subjects",
                 "S01,S02", "--val-subjects", "S03", "--test-subjects", "S04", "--trials", "3", "--obs-steps", "50",
                 "--threads", "1", "--max-windows", "100", "--out", str(out), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    assert set(res["best"]) >= {"params", "value", "command"}
    assert [t["number"] for t in res["trials"]] == [0, 1, 2]
    for t in res["trials"]:
        assert set(t) >= {"number", "params", "value", "state"} and t["state"] == "COMPLETE"
        assert 4 <= t["params"]["set.lin_lags"] <= 40
    assert res["best"]["value"] == min(t["value"] for t in res["trials"])
    cmd = res["best"]["command"]
    assert cmd.startswith("exotraj train --model linear --dataset synthetic --train-subjects S01,S02 "
                          "--test-subjects S04") and f"--set lin_lags={res['best']['params']['set.lin_lags']}" in cmd
    assert "S03" not in cmd
    best = tomllib.loads((out / "best_train.toml").read_text())
    assert best["set"]["lin_lags"] == res["best"]["params"]["set.lin_lags"] and best["train-subjects"] == "S01,S02"
    for name in ("optimization_history", "param_importances", "parallel_coordinate"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 1000
    printed = capsys.readouterr()
    assert printed.err.count(" complete (") == 3 and "| trial | state | ADE@40 | set.lin_lags |" in printed.out
    # the best configuration trains as it is
    assert main(["train", "--config", str(out / "best_train.toml"), "--out", str(tmp_path / "best"),
                 "--no-progress"]) == 0
    # a second run of the same study adds nothing: its budget is spent
    assert main(["sweep", "--space", str(sp), "--model", "linear", "--dataset", "synthetic", "--train-subjects",
                 "S01,S02", "--val-subjects", "S03", "--trials", "3", "--out", str(out), "--json", str(js)]) == 0
    assert len(json.loads(js.read_text())["trials"]) == 3


class _AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial):
        return True


def test_pruning_stops_a_trial_on_its_validation_curve(tmp_path):
    space = parse_space({"lr": {"kind": "log-float", "low": 1e-4, "high": 1e-2}}, "fastfm", fixed=TINY_FM)
    cfg = SweepConfig(model="fastfm", space=space, out=str(tmp_path), trials=2, max_steps=6, val_every=2,
                      fixed=TINY_FM, **DATA)
    res = run_sweep(cfg, pruner=_AlwaysPrune(), log=lambda s: None)
    assert [t["state"] for t in res.trials] == ["PRUNED", "PRUNED"] and res.best is None
    assert [t["steps"] for t in res.trials] == [[2], [2]]      # stopped at the first validation check
    study = optuna.load_study(study_name=cfg.study, storage=cfg.storage_url)
    assert all(list(t.intermediate_values) == [2] for t in study.trials)


def _check_budget(storage: str, study_name: str, n: int) -> None:
    study = optuna.load_study(study_name=study_name, storage=storage)
    real = [t for t in study.trials if not t.user_attrs.get("over_budget")]
    assert len(real) == n and sorted(t.number for t in real) == list(range(n))
    assert all(t.state.name == "COMPLETE" for t in real)
    assert all(t.state.name == "FAIL" for t in study.trials if t.user_attrs.get("over_budget"))


def test_a_trial_claimed_past_the_budget_is_not_run(tmp_path, monkeypatch):
    """The race of two workers for the last trial: the loser's trial number is past the budget."""
    import exotraj.evaluation.sweep as S

    space = parse_space(LIN_SPACE, "linear")
    cfg = SweepConfig(model="linear", space=space, out=str(tmp_path), trials=1, **DATA)
    study = S.open_study(cfg)
    t = study.ask()
    study.tell(t, 1.0)                          # the other worker's trial: the budget is spent
    calls = []
    real = S._real_trials
    monkeypatch.setattr(S, "_real_trials", lambda st: [] if not calls and not calls.append(1) else real(st))
    assert S.run_worker(cfg, log=lambda s: None) == 0      # it saw room, claimed trial 1, ran nothing
    trials = optuna.load_study(study_name=cfg.study, storage=cfg.storage_url).trials
    assert [(x.number, x.state.name, x.user_attrs.get("over_budget")) for x in trials] == [
        (0, "COMPLETE", None), (1, "FAIL", True)]
    assert [r["number"] for r in S.summarize(cfg, log=lambda s: None).trials] == [0]
    assert not (tmp_path / "trials").exists()


@pytest.mark.slow
def test_two_workers_share_one_sqlite_study(tmp_path):
    space = parse_space(LIN_SPACE, "linear")
    cfg = SweepConfig(model="linear", space=space, out=str(tmp_path), trials=5, jobs=2, **DATA)
    res = run_sweep(cfg, log=lambda s: None)
    _check_budget(cfg.storage_url, cfg.study, 5)
    assert [t["number"] for t in res.trials] == [0, 1, 2, 3, 4]
    # every trial was run by exactly one worker: one run folder each, its one seed
    runs = sorted(p.relative_to(tmp_path / "trials").as_posix() for p in (tmp_path / "trials").glob("*/*"))
    assert runs == [f"{i:04d}/seed0" for i in range(5)]


# -- PostgreSQL: a local server started by the test -----------------------------------------------
def _pg_bin(name: str) -> str | None:
    """A PostgreSQL server binary: on PATH, in /usr/local/bin, or in Debian's versioned folder."""
    found = shutil.which(name) or (f"/usr/local/bin/{name}" if os.access(f"/usr/local/bin/{name}", os.X_OK) else None)
    debian = sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{name}"))
    return found or (str(debian[-1]) if debian else None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url():
    pytest.importorskip("psycopg2", reason="psycopg2 is not installed (pip install -e '.[sweep]')")
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not initdb or not pg_ctl:
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not found")
    base = Path(tempfile.mkdtemp(prefix="exotraj-pg-"))
    prefix: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root
        import pwd

        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            user = pwd.getpwnam("nobody")
        os.chown(base, user.pw_uid, user.pw_gid)
        runuser = shutil.which("runuser")
        if runuser is None:
            pytest.skip("running as root and no runuser to start PostgreSQL as another user")
        prefix = [runuser, "-u", user.pw_name, "--"]
    data, sock, port = base / "data", base, _free_port()

    def run(*cmd):
        return subprocess.run(prefix + list(cmd), capture_output=True, text=True, timeout=120)

    r = run(initdb, "-D", str(data), "-A", "trust", "-U", "exotraj")
    if r.returncode != 0:
        shutil.rmtree(base, ignore_errors=True)
        pytest.skip(f"initdb failed: {(r.stderr or r.stdout).strip()[-300:]}")
    r = run(pg_ctl, "-D", str(data), "-l", str(base / "log"), "-w", "-t", "60", "-o",
            f"-k {sock} -p {port} -c listen_addresses=''", "start")
    if r.returncode != 0:
        log = (base / "log").read_text()[-300:] if (base / "log").exists() else ""
        shutil.rmtree(base, ignore_errors=True)
        pytest.skip(f"PostgreSQL did not start: {(r.stderr or r.stdout).strip()[-200:]} {log}")
    try:
        yield f"postgresql+psycopg2://exotraj@/postgres?host={sock}&port={port}"
    finally:
        run(pg_ctl, "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(base, ignore_errors=True)


@pytest.mark.slow
def test_two_machines_share_one_postgres_study(tmp_path, postgres_url):
    """Two independent sweep processes (as on two machines) on one PostgreSQL study."""
    sp = tmp_path / "s.toml"
    sp.write_text('[set.lin_lags]\nkind = "int"\nlow = 4\nhigh = 40\n')
    argv = [sys.executable, "-m", "exotraj.cli", "sweep", "--space", str(sp), "--model", "linear",
            "--dataset", "synthetic", "--train-subjects", "S01,S02", "--val-subjects", "S03", "--trials", "4",
            "--obs-steps", "50", "--threads", "1", "--max-windows", "100", "--storage", postgres_url,
            "--study", "shared"]
    procs = [subprocess.Popen(argv + ["--out", str(tmp_path / f"m{k}"), "--sampler-seed", str(k)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    _check_budget(postgres_url, "shared", 4)
    ran = sorted(p.parent.name for k in range(2) for p in (tmp_path / f"m{k}" / "trials").glob("*/seed0"))
    assert ran == [f"{i:04d}" for i in range(4)]          # each trial run once, by one of the two
