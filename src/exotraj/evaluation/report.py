"""``exotraj report``: run (or reuse) every evaluation step and write one Markdown report.

Each step is an ``exotraj`` sub-command run as a subprocess (one failing step does not stop the
others); its JSON is cached in ``DIR/<json>``: a step whose JSON exists is skipped unless
``--force`` (so an interrupted report resumes where it stopped). Trained models live in
``DIR/runs/...`` and are reused by the steps. The figures (:mod:`exotraj.evaluation.figures`)
are made in-process from the cached JSON and runs. ``DIR/README.md`` collects tables, figures
and the exact command of each step.

The steps are the declarative list :func:`steps`: name, command arguments, JSON file, other
outputs, and how to read them into Markdown.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from exotraj.errors import ConfigError

BUDGETS = {
    # tiny: seconds per step, for tests; quick: about 2 min per trained model; full: the models engineer's budget
    "tiny": dict(max_steps=20, max_minutes=None, stride=50, max_windows=64, max_s=4.0, usage="16,20,40", tp_usage=40,
                 horizons="20,40", alphas="0,1", obs="50,250", control_trials=1, cosim_s=3.0, cosim_tps=1,
                 mpc_steps=300, bench_iters=20, latency_n=20, nfe="1,3"),
    "quick": dict(max_steps=100000, max_minutes=2.0, stride=20, max_windows=3000, max_s=60.0, usage="16,20,40,80,100",
                  tp_usage=100, horizons="20,40,60,100", alphas="0,0.5,1,2", obs="50,250,500", control_trials=4,
                  cosim_s=20.0, cosim_tps=2, mpc_steps=4000, bench_iters=200, latency_n=100, nfe="1,3,10"),
    "full": dict(max_steps=100000, max_minutes=5.5, stride=10, max_windows=None, max_s=None, usage="16,20,40,80,100",
                 tp_usage=100, horizons="20,40,60,100", alphas="0,0.5,1,2", obs="50,250,500", control_trials=None,
                 cosim_s=None, cosim_tps=2, mpc_steps=None, bench_iters=300, latency_n=200, nfe="1,3,10"),
}


def _exe() -> list:
    here = Path(sys.executable).parent / "exotraj"
    return [str(here)] if here.exists() else [sys.executable, "-m", "exotraj.cli"]


@dataclass
class ReportConfig:
    dataset: str = "synthetic"
    root: str | None = None
    out: Path = Path("report")
    budget: str = "quick"
    train_subjects: list | None = None
    test_subjects: list | None = None
    exe: list = field(default_factory=lambda: _exe())

    def __post_init__(self):
        if self.budget not in BUDGETS:
            raise ConfigError(f"--budget must be one of {', '.join(BUDGETS)}, got {self.budget!r}")
        self.out = Path(self.out)


@dataclass(frozen=True)
class Step:
    """One report step: ``args`` of ``exotraj`` (the command), the JSON it leaves in DIR
    (``json``), other outputs, ``stdout_json``: the command prints its JSON (captured into the
    file), ``section``: title in the README, ``table``: JSON -> Markdown, ``imports``: existing
    files copied as this step's cached JSON when present (a comparison finished elsewhere)."""

    name: str
    args: list
    json: str
    outputs: tuple = ()
    stdout_json: bool = False
    section: str = ""
    table: Callable | None = None
    imports: tuple = ()
    md: str | None = None


def _subjects(cfg: ReportConfig) -> tuple[list, list]:
    train, test = list(cfg.train_subjects or []), list(cfg.test_subjects or [])
    if not train or not test:
        from exotraj.data.readers import load_dataset

        subjects = sorted({t.subject for t in load_dataset(cfg.dataset, cfg.root, None)})
        test = test or (subjects[-2:] if len(subjects) > 2 else subjects[-1:])
        train = train or [s for s in subjects if s not in test]
    return train, test


def steps(cfg: ReportConfig, train: list, test: list) -> list[Step]:
    b = BUDGETS[cfg.budget]
    D = cfg.out
    data = ["--dataset", cfg.dataset] + (["--root", str(cfg.root)] if cfg.root else [])
    split = ["--train-subjects", ",".join(train), "--test-subjects", ",".join(test)]
    train_budget = ["--preset", "cpu", "--threads", "1", "--batch-size", "64", "--max-steps", str(b["max_steps"]),
                    "--lr", "1e-3", "--warmup-steps", str(min(50, b["max_steps"] - 1)),
                    "--val-every", str(min(100, b["max_steps"])), "--patience", "1000", "--no-progress"] + \
        (["--max-minutes", str(b["max_minutes"])] if b["max_minutes"] else [])
    evalw = ["--stride", str(b["stride"])] + (["--max-windows", str(b["max_windows"])] if b["max_windows"] else [])
    ab_budget = ["--runs", str(D / "runs" / "ablation"), "--max-steps", str(b["max_steps"]), "--threads", "1",
                 "--stride", str(b["stride"])] + (["--max-minutes", str(b["max_minutes"])] if b["max_minutes"] else []) + \
        (["--max-windows", str(b["max_windows"])] if b["max_windows"] else [])
    runs = D / "runs" / "ablation"
    fast = str(runs / f"fastfm_tp40_a1")
    plain = str(runs / f"fastfm_tp40_a0")
    from exotraj.evaluation import tables as T

    return [
        Step("compare", ["compare", *data, *split, *train_budget, *evalw, "--latency-n", str(b["latency_n"]),
                         "--out", str(D / "runs" / "compare"), "--json", str(D / "compare.json"),
                         "--markdown", str(D / "compare.md")],
             "compare.json", ("compare.md",), section="Predictors: cross-subject and InDist accuracy, latency",
             table=T.compare, imports=(str(D / "predictors.json"),), md="compare.md"),
        Step("control", ["control-eval", *data, "--subjects", test[0]] +
             (["--max-trials", str(b["control_trials"])] if b["control_trials"] else []) +
             ["--json", str(D / "control.json"), "--md", str(D / "control.md"),
              "--plot", str(D / "control_torque_angle.png")],
             "control.json", ("control.md", "control_torque_angle.png"), section="Torque: MPC vs PD (true future)",
             table=T.control, md="control.md"),
        Step("cosim", ["cosim", *data, "--subjects", ",".join(test), "--trials-per-subject", str(b["cosim_tps"])] +
             (["--max-s", str(b["cosim_s"])] if b["cosim_s"] else []) +
             ["--json", str(D / "cosim.json"), "--md", str(D / "cosim.md"), "--plot", str(D / "cosim.png"),
              "--no-progress"],
             "cosim.json", ("cosim.md", "cosim.png"), section="Co-simulation: MPC vs PD vs zero torque",
             table=T.cosim, md="cosim.md"),
        Step("ablation_horizon", ["ablate", "horizon", *data, *split, *ab_budget, "--pred-steps", b["horizons"],
                                  "--json", str(D / "ablation_horizon.json")],
             "ablation_horizon.json", section="Ablation: prediction horizon T_p (fast FM, NFE 1)", table=T.ablation),
        Step("ablation_alpha", ["ablate", "alpha", *data, *split, *ab_budget, "--alphas", b["alphas"],
                                "--json", str(D / "ablation_alpha.json")],
             "ablation_alpha.json", section="Ablation: one-step loss weight alpha (fast FM, NFE 1)", table=T.ablation),
        Step("ablation_usage_steps", ["ablate", "usage-steps", *data, *split, *ab_budget,
                                      "--pred-steps", str(b["tp_usage"]), "--usage-steps", b["usage"]] +
             (["--max-s", str(b["max_s"])] if b["max_s"] else []) + ["--json", str(D / "ablation_usage_steps.json")],
             "ablation_usage_steps.json", section="Ablation: usage steps L (closed loop, replay of held-out trials)",
             table=T.ablation),
        Step("ablation_uv_ratio", ["ablate", "uv-ratio", "--from-json", str(D / "control.json"),
                                   "--json", str(D / "ablation_uv_ratio.json")],
             "ablation_uv_ratio.json", section="Ablation: MPC U/V ratio", table=T.ablation),
        Step("ablation_obs_steps", ["ablate", "obs-steps", "--model", "fastfm", *data, *split, *train_budget, *evalw,
                                    "--obs-steps-list", b["obs"], "--out", str(D / "runs" / "obs_steps"),
                                    "--json", str(D / "ablation_obs_steps.json")],
             "ablation_obs_steps.json", section="Ablation: observation length T_o (fast FM)", table=T.obs_steps),
        Step("ablation_nfe", ["ablate", "nfe", fast, *data, "--nfe", b["nfe"], *evalw,
                              "--json", str(D / "ablation_nfe.json")],
             "ablation_nfe.json", section="Ablation: network evaluations, fast FM (alpha 1)", table=T.nfe),
        Step("ablation_nfe_fm", ["ablate", "nfe", plain, *data, "--nfe", b["nfe"], *evalw,
                                 "--json", str(D / "ablation_nfe_fm.json")],
             "ablation_nfe_fm.json", section="Ablation: network evaluations, plain FM (alpha 0)", table=T.nfe),
        Step("control_bench_mpc", ["bench", "mpc", *data, "--subjects", test[0]] +
             (["--max-steps", str(b["mpc_steps"])] if b["mpc_steps"] else []) + ["--json"],
             "control_bench_mpc.json", stdout_json=True, section="Benchmark: MPC solve time", table=T.bench_mpc),
        Step("bench_predictor", ["bench", "predictor", fast, plain, "--json", "--nfe", b["nfe"], "--runtimes", "torch",
                                 "--iters", str(b["bench_iters"]), "--out", str(D / "bench_predictor.json")],
             "bench_predictor.json", section="Benchmark: predictor latency (batch 1, 1 thread)", table=T.bench_predictor),
    ]


def command_text(step: Step) -> str:
    return "exotraj " + " ".join(shlex.quote(str(a)) for a in step.args)


def _valid_json(path: Path) -> bool:
    try:
        json.loads(path.read_text())
        return True
    except (OSError, ValueError):
        return False


def run_step(step: Step, cfg: ReportConfig, log_file: Path) -> tuple[bool, str]:
    """Run one step as a subprocess; (ok, message). JSON printed to stdout is captured."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    target = cfg.out / step.json
    tmp = target.with_name(target.name + ".partial")
    with open(log_file, "a") as lf:
        lf.write(f"\n==== {step.name}: {command_text(step)}\n")
        lf.flush()
        out = subprocess.PIPE if step.stdout_json else lf
        proc = subprocess.run([*cfg.exe, *map(str, step.args)], stdout=out, stderr=lf, env=env, text=True)
    if proc.returncode != 0:
        return False, f"exit code {proc.returncode} (see {log_file})"
    if step.stdout_json:
        tmp.write_text(proc.stdout)
        if not _valid_json(tmp):
            return False, "did not print valid JSON"
        tmp.replace(target)
    if not _valid_json(target):
        return False, f"left no valid {target.name}"
    return True, "ok"


def run_report(cfg: ReportConfig, only: list | None = None, force: bool = False, list_only: bool = False,
               figures: bool = True, step_list: list[Step] | None = None, log: Callable = print,
               reuse: dict | None = None) -> int:
    cfg.out.mkdir(parents=True, exist_ok=True)
    train, test = _subjects(cfg)
    todo = step_list if step_list is not None else steps(cfg, train, test)
    if reuse:  # --reuse STEP=PATH: a finished result from elsewhere, used as the step's cached JSON
        known = {s.name: s for s in todo}
        for k, v in reuse.items():
            if k not in known:
                raise ConfigError(f"--reuse: unknown step {k!r}; steps: {', '.join(known)}")
            if not Path(v).exists():
                raise ConfigError(f"--reuse {k}={v}: no such file")
            todo = [Step(**{**s.__dict__, "imports": (*s.imports, v)}) if s.name == k else s for s in todo]
    names = [s.name for s in todo] + ["figures"]
    if only:
        bad = [n for n in only if n not in names]
        if bad:
            raise ConfigError(f"--only: unknown step(s) {bad}; steps: {', '.join(names)}")
    if list_only:
        for s in todo:
            log(f"{s.name}: {command_text(s)}")
        return 0
    state_path = cfg.out / "report_state.json"
    state = json.loads(state_path.read_text()) if state_path.exists() and _valid_json(state_path) else {}
    log_file = cfg.out / "report.log"
    t_all = time.perf_counter()
    failed = []
    bar = tqdm(todo, desc="report", unit="step", file=sys.stderr, disable=not sys.stderr.isatty())
    for s in bar:
        bar.set_postfix_str(s.name)
        target = cfg.out / s.json
        selected = only is None or s.name in only
        if not force or not selected:
            if not target.exists():
                for src in s.imports:
                    if Path(src).exists() and Path(src).resolve() != target.resolve() and _valid_json(Path(src)):
                        shutil.copyfile(src, target)
                        state[s.name] = {"status": "imported", "from": src, "at": time.strftime("%Y-%m-%d %H:%M:%S")}
                        log(f"[{s.name}] imported {src} -> {target}")
                        break
            if target.exists() and _valid_json(target):
                log(f"[{s.name}] cached ({target.name}), skipped")
                continue
        if not selected:
            log(f"[{s.name}] not selected (--only), no cached JSON")
            continue
        t0 = time.perf_counter()
        log(f"[{s.name}] running: {command_text(s)}")
        ok, msg = run_step(s, cfg, log_file)
        dt = time.perf_counter() - t0
        state[s.name] = {"status": "ok" if ok else "failed", "message": msg, "seconds": round(dt, 1),
                         "command": command_text(s), "budget": cfg.budget, "at": time.strftime("%Y-%m-%d %H:%M:%S")}
        state_path.write_text(json.dumps(state, indent=1))
        log(f"[{s.name}] {'done' if ok else 'FAILED: ' + msg} in {dt:.0f} s")
        if not ok:
            failed.append(s.name)
        write_readme(cfg, todo, state, None, train, test)  # partial results survive an interruption
    fig_info = None
    if figures and (only is None or "figures" in only):
        t0 = time.perf_counter()
        fig_path = cfg.out / "figures.json"
        if fig_path.exists() and _valid_json(fig_path) and not force:
            log("[figures] cached (figures.json), skipped")
            fig_info = json.loads(fig_path.read_text())
        else:
            try:
                from exotraj.evaluation.figures import make_figures

                fig_info = make_figures(cfg, train, test, log=log)
                fig_path.write_text(json.dumps(fig_info, indent=1, default=float))
                log(f"[figures] done in {time.perf_counter() - t0:.0f} s")
            except Exception as e:  # a figure must not lose the report
                failed.append("figures")
                log(f"[figures] FAILED: {type(e).__name__}: {e}")
    elif (cfg.out / "figures.json").exists():
        fig_info = json.loads((cfg.out / "figures.json").read_text())
    state_path.write_text(json.dumps(state, indent=1))
    write_readme(cfg, todo, state, fig_info, train, test)
    log(f"report: {cfg.out / 'README.md'} in {time.perf_counter() - t_all:.0f} s"
        + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def _recorded_command(cfg: ReportConfig, step: Step, data: dict | list | None) -> str | None:
    if isinstance(data, dict):
        c = data.get("command") or (data.get("meta") or {}).get("command")
        if isinstance(c, str) and not c.rstrip().endswith("..."):
            return c
    if step.md and (cfg.out / step.md).exists():
        text = (cfg.out / step.md).read_text()
        for line in text.splitlines()[:8]:
            if "exotraj " in line:
                i = line.index("exotraj ")
                return line[i:].strip().strip("`")
    return None


def write_readme(cfg: ReportConfig, todo: list[Step], state: dict, fig_info: dict | None, train, test) -> Path:
    from exotraj.evaluation import tables as T

    b = BUDGETS[cfg.budget]
    lines = ["# exotraj results", "",
             f"Generated by `exotraj report --dataset {cfg.dataset}"
             + (f" --root {cfg.root}" if cfg.root else "") + f" --out {cfg.out} --budget {cfg.budget}` "
             f"({time.strftime('%Y-%m-%d')}). Dataset **{cfg.dataset}**, training subjects {', '.join(train)}, "
             f"held-out (cross-subject) subjects {', '.join(test)}.", "",
             f"Budget **{cfg.budget}**: models trained on the CPU with 1 torch thread, cpu preset, at most "
             f"{b['max_minutes'] or 'no limit on'} min and {b['max_steps']} steps each; evaluation window stride "
             f"{b['stride']}" + (f", at most {b['max_windows']} windows per set" if b["max_windows"] else "") +
             ". These are small CPU models with short budgets, not the paper's 6 M-parameter models trained for "
             "200 epochs on a GPU: compare rankings and trends, not absolute numbers.",
             "", "Each step is cached as `<step>.json` in this folder; `exotraj report` reruns only the missing ones "
             "(`--force` reruns, `--only a,b` selects). A step marked *cached* came from an earlier run whose own "
             "command is shown.", ""]
    lines += ["| step | status | seconds |", "|---|---|---|"]
    for s in todo:
        st = state.get(s.name, {})
        status = st.get("status") or ("cached" if (cfg.out / s.json).exists() else "missing")
        lines.append(f"| {s.name} | {status} | {st.get('seconds', '—')} |")
    lines.append("")
    for s in todo:
        lines += [f"## {s.section or s.name}", ""]
        path = cfg.out / s.json
        data = json.loads(path.read_text()) if path.exists() and _valid_json(path) else None
        rec = _recorded_command(cfg, s, data)
        lines += ["```", rec or command_text(s), "```", ""]
        if rec and rec != command_text(s):
            lines += [f"(The report's own command for this step, run when `{s.json}` is missing: "
                      f"`{command_text(s)}`.)", ""]
        if data is None:
            lines += [f"*Not available: {state.get(s.name, {}).get('message', 'not run')}.*", ""]
            continue
        try:
            lines += [s.table(data) if s.table else T.generic(data), ""]
        except Exception as e:  # a table format change must not lose the report
            lines += [f"*Table could not be rendered ({type(e).__name__}: {e}); see `{s.json}`.*", ""]
        for o in s.outputs:
            if o.endswith(".png") and (cfg.out / o).exists():
                lines += [f"![{o}]({o})", ""]
            elif o.endswith(".md") and (cfg.out / o).exists():
                lines += [f"Full report: [{o}]({o}).", ""]
    if fig_info:
        lines += ["## Figures", ""]
        for f in fig_info.get("figures", []):
            lines += [f"### {f['title']}", "", f.get("note", ""), "", f"![{f['file']}]({f['file']})", ""]
        if fig_info.get("latency_ms"):
            lines += ["Batch-1 latency measured for the histograms (ms, 1 thread):", "",
                      "| model | median | p99 |", "|---|---|---|"]
            for k, v in fig_info["latency_ms"].items():
                lines.append(f"| {k} | {v['median']:.2f} | {v['p99']:.2f} |")
            lines.append("")
    text = "\n".join(lines).rstrip() + "\n"
    out = cfg.out / "README.md"
    out.write_text(text)
    return out


def finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)
