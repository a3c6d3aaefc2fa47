"""Hyperparameter search over ``exotraj train`` options and model keys (Optuna).

Each trial trains the predictor on the training subjects with the parameters its sampler
(TPE) draws from the :class:`~exotraj.evaluation.sweep_space.SearchSpace`, once per seed, and
scores it on the validation subjects: the objective is their combined ADE at horizon 40
(:func:`exotraj.models.evaluate.evaluate_windows`, as ``exotraj evaluate`` computes it), the
mean over the seeds, minimised. Validation subjects are never test subjects of the split.

Pruning: at every validation check of the training loop (``val_every``) the first seed's run
scores its current (EMA) weights on the validation subjects and reports that ADE as the
intermediate value; the pruner (median by default: stop when the value is worse than the
median of the earlier trials at the same step) ends the trial there.

Budget: ``trials`` counts the trials of the whole study, so workers that share one study (the
``jobs`` worker processes of this machine, or other machines on the same ``storage``) stop
together at that total; a worker that takes a trial number past the budget in a race with
another marks it failed with the user attribute ``over_budget`` without running it, and such
trials are left out of the results. ``max_minutes``: no worker starts a trial after that many
minutes (a started trial runs to its own budget, ``trial_minutes``).

Storage: an SQLite file in the output folder by default; any database URL Optuna accepts
(``postgresql://user@host/db``) shares one study between machines (``load_if_exists``).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from exotraj.data.channels import DEFAULT_FEATURES
from exotraj.errors import ConfigError, ExotrajError
from exotraj.evaluation.sweep_space import SearchSpace
from exotraj.validation import check_positive_int, int_min, positive, positive_int, validate_fields

PRUNERS = ("median", "none")
#: the objective's horizon step (ADE over the first 40 predicted steps, 200 ms)
OBJECTIVE_HORIZON = 40


def require_optuna():
    try:
        import optuna
    except ImportError:
        raise ExotrajError("exotraj sweep needs Optuna: pip install -e '.[sweep]'") from None
    return optuna


@dataclass(frozen=True)
class SweepConfig:
    """A sweep: the predictor and its data, the space, the budget, the study.

    ``val_subjects``: the objective's subjects (refused when they are test or training
    subjects); ``train_subjects`` empty: every subject that is neither. ``fixed``: model keys
    every trial sets (``--set``). Per trial: ``seeds``, ``max_steps``, ``trial_minutes``,
    ``val_every``, ``obs_steps``, ``threads`` (torch threads). ``stride`` / ``max_windows``: the
    validation windows scored (every ``stride``-th, at most ``max_windows`` evenly spaced).
    ``jobs``: worker processes of this machine on the study. ``storage``: None = SQLite
    ``<out>/sweep.db``. ``trials`` / ``max_minutes``: the budget (:func:`run_sweep` needs one). ``sampler_seed``:
    the TPE seed of worker 0 (worker k: + k); None: random, so that machines sharing a study do
    not draw the same first parameters."""

    model: str
    dataset: str
    space: SearchSpace
    val_subjects: tuple[str, ...]
    out: str
    root: str | None = None
    features: str = DEFAULT_FEATURES
    train_subjects: tuple[str, ...] = ()
    test_subjects: tuple[str, ...] = ()
    split_seed: int = 0
    preset: str = "cpu"
    fixed: dict = field(default_factory=dict)
    trials: int | None = None
    max_minutes: float | None = positive(None, allow_none=True)
    seeds: tuple[int, ...] = (0,)
    jobs: int = positive_int(1)
    max_steps: int | None = None
    trial_minutes: float | None = positive(None, allow_none=True)
    val_every: int | None = None
    obs_steps: int | None = None
    threads: int | None = None
    stride: int = positive_int(10)
    max_windows: int | None = 2000
    pruner: str = "median"
    pruner_startup_trials: int = int_min(5, minimum=0)
    pruner_warmup_steps: int = int_min(0, minimum=0)
    sampler_seed: int | None = None
    storage: str | None = None
    study: str = "exotraj-sweep"

    def __post_init__(self):
        validate_fields(self, "sweep")
        for k in ("trials", "max_steps", "val_every", "obs_steps", "threads", "max_windows"):
            if getattr(self, k) is not None:
                check_positive_int(getattr(self, k), f"sweep.{k}")
        for k in ("val_subjects", "train_subjects", "test_subjects", "seeds"):
            object.__setattr__(self, k, tuple(getattr(self, k)))
        if not self.val_subjects:
            raise ConfigError("sweep: name the validation subject(s) of the objective (--val-subjects)")
        test = sorted(set(self.val_subjects) & set(self.test_subjects))
        if test:
            raise ConfigError(f"sweep: validation subject(s) {test} are test subjects of the split; a search must "
                              f"never choose on the test subjects: take another --val-subjects")
        both = sorted(set(self.val_subjects) & set(self.train_subjects))
        if both:
            raise ConfigError(f"sweep: subject(s) {both} are both training and validation subjects")
        both = sorted(set(self.train_subjects) & set(self.test_subjects))
        if both:
            raise ConfigError(f"sweep: subject(s) {both} are both training and test subjects")
        if not self.seeds:
            raise ConfigError("sweep: --seeds is empty")
        if self.pruner not in PRUNERS:
            raise ConfigError(f"sweep: pruner must be one of {PRUNERS}, got {self.pruner!r}")
        if not self.study:
            raise ConfigError("sweep: the study name is empty")

    @property
    def storage_url(self) -> str:
        return self.storage or f"sqlite:///{(Path(self.out) / 'sweep.db').resolve()}"


# -- one trial ------------------------------------------------------------------------------------
def objective_ade(model, ws, max_windows: int | None) -> float:
    """Combined ADE at horizon 40 (or the longest horizon the model predicts) on ``ws``."""
    from exotraj.models.evaluate import evaluate_windows

    m = evaluate_windows(model, ws, max_windows=max_windows)
    if not m.get("n_windows"):
        raise ExotrajError("no validation windows: the validation subjects' trials are shorter than T_o + T_p")
    ade = m["ade"]["combined"]
    key = str(OBJECTIVE_HORIZON) if str(OBJECTIVE_HORIZON) in ade else max(ade, key=int)
    return float(ade[key])


class _Data:
    """The prepared trials and the split of one worker (loaded once per process)."""

    def __init__(self, cfg: SweepConfig):
        from exotraj.data.preprocess import load_prepared
        from exotraj.data.splits import SplitConfig, make_split

        wanted = list(cfg.train_subjects) + list(cfg.val_subjects) if cfg.train_subjects else None
        self.P, self.prep = load_prepared(cfg.dataset, cfg.root, cfg.features, wanted)
        have = {p.trial.subject for p in self.P}
        missing = sorted(set(cfg.val_subjects) - have)
        if missing:
            raise ConfigError(f"validation subject(s) {missing} not in the dataset (has {sorted(have)})")
        train = list(cfg.train_subjects) or sorted(have - set(cfg.val_subjects) - set(cfg.test_subjects))
        self.train_subjects = train
        self.split = make_split(self.P, train, list(cfg.val_subjects), SplitConfig(seed=cfg.split_seed))
        self._ws: dict = {}

    def val_windows(self, timing, stride: int):
        from exotraj.data.windows import WindowSet

        key = (timing.obs_steps, timing.pred_steps)
        if key not in self._ws:
            self._ws[key] = WindowSet(self.P, self.split.test["crosssub"], timing, stride=stride)
        return self._ws[key]


def _train_config(cfg: SweepConfig, train_params: dict, seed: int):
    from exotraj.models.train import TrainConfig

    d = {k: v for k, v in train_params.items() if k != "obs_steps"}
    for k, v in (("max_steps", cfg.max_steps), ("max_minutes", cfg.trial_minutes), ("val_every", cfg.val_every),
                 ("num_threads", cfg.threads)):
        if v is not None:
            d[k] = v
    return TrainConfig(**d, seed=seed)


def run_trial(trial, cfg: SweepConfig, data: _Data, log=None) -> float:
    """Train and score one trial (every seed); the mean validation ADE. Raises
    ``optuna.TrialPruned`` when the pruner stops the first seed's run."""
    import optuna

    from exotraj.models.fit import FitRecipe, fit_predictor

    params = cfg.space.suggest(trial)
    trial.set_user_attr("train_subjects", data.train_subjects)
    train_p, model_p = cfg.space.split(params)
    values, steps = [], []
    for i, seed in enumerate(cfg.seeds):
        recipe = FitRecipe(preset=cfg.preset, train=_train_config(cfg, train_p, seed),
                           obs_steps=train_p.get("obs_steps", cfg.obs_steps), dataset=cfg.dataset,
                           split_seed=cfg.split_seed, progress=False)
        ws = data.val_windows(recipe.timing(), cfg.stride)

        def report(model, step, _val_loss):
            # the pruner reads the first seed's curve only: the steps of later seeds would repeat
            trial.report(objective_ade(model, ws, cfg.max_windows), step)
            return trial.should_prune()

        run_dir = Path(cfg.out) / "trials" / f"{trial.number:04d}" / f"seed{seed}"
        model, s = fit_predictor(cfg.model, data.P, data.split, data.prep, recipe, run_dir,
                                 overrides=dict(cfg.fixed, **model_p), log=log or (lambda _m: None),
                                 on_validation=report if i == 0 else None)
        steps.append(s["steps"])
        trial.set_user_attr("steps", steps)
        if s["stopped"] == "pruned":
            raise optuna.TrialPruned(f"pruned at step {s['steps']}")
        values.append(objective_ade(model, ws, cfg.max_windows))
    trial.set_user_attr("seed_values", values)
    return float(sum(values) / len(values))


# -- workers --------------------------------------------------------------------------------------
def make_storage(cfg: SweepConfig):
    optuna = require_optuna()
    url = cfg.storage_url
    kw = {}
    if url.startswith("sqlite"):
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        # several worker processes write one file: wait for its lock instead of failing
        kw["engine_kwargs"] = {"connect_args": {"timeout": 120}}
    for attempt in range(6):
        try:
            return optuna.storages.RDBStorage(url, **kw)
        except ImportError as e:
            raise ExotrajError(f"storage {url.split(':')[0]}: database driver missing ({e})") from None
        except Exception as e:  # noqa: BLE001 - SQLAlchemy's errors: unreachable server, bad URL, races
            # workers that open a fresh database together race to create its tables (PostgreSQL:
            # "duplicate key ... pg_type"); the loser finds them on a later try
            if attempt == 5:
                raise ExotrajError(f"storage {_redact(url)}: cannot open ({type(e).__name__}: {e})") from None
            time.sleep(0.5 + attempt + 0.1 * (os.getpid() % 7))


def _pruner(cfg: SweepConfig):
    import optuna

    if cfg.pruner == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=cfg.pruner_startup_trials,
                                       n_warmup_steps=cfg.pruner_warmup_steps)


def open_study(cfg: SweepConfig, worker: int = 0, pruner=None):
    """The study (created on first use, loaded after), its sampler seeded per worker."""
    optuna = require_optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the sweep prints its own progress lines
    seed = None if cfg.sampler_seed is None else cfg.sampler_seed + worker
    return optuna.create_study(storage=make_storage(cfg), study_name=cfg.study, direction="minimize",
                               load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=seed),
                               pruner=pruner or _pruner(cfg))


def _real_trials(study) -> list:
    return [t for t in study.get_trials(deepcopy=False) if not t.user_attrs.get("over_budget")]


def _params_text(params: dict) -> str:
    return ", ".join(f"{k}={_fmt(v)}" for k, v in params.items())


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def run_worker(cfg: SweepConfig, worker: int = 0, deadline: float | None = None, pruner=None, log=None) -> int:
    """Run trials of the study until its trial budget or ``deadline`` (epoch seconds); returns
    the number of trials this worker ran. One progress line per finished trial."""
    optuna = require_optuna()
    from optuna.trial import TrialState

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    study = open_study(cfg, worker, pruner)
    data = _Data(cfg)
    ran = 0
    while True:
        if deadline is not None and time.time() >= deadline:
            break
        if cfg.trials is not None and len(_real_trials(study)) >= cfg.trials:
            break
        trial = study.ask()
        if cfg.trials is not None:
            # trial numbers are handed out by the storage, so they order the workers' claims
            ahead = sum(1 for t in _real_trials(study) if t.number < trial.number)
            if ahead >= cfg.trials:
                trial.set_user_attr("over_budget", True)
                study.tell(trial, state=TrialState.FAIL)
                break
        t0 = time.perf_counter()
        state, value, note = TrialState.COMPLETE, None, ""
        try:
            value = run_trial(trial, cfg, data)
        except optuna.TrialPruned as e:
            state, note = TrialState.PRUNED, str(e)
        except (ExotrajError, ValueError, RuntimeError) as e:
            state, note = TrialState.FAIL, f"{type(e).__name__}: {e}"
            trial.set_user_attr("error", note)
        except BaseException:
            study.tell(trial, state=TrialState.FAIL)
            raise
        if state == TrialState.COMPLETE:
            study.tell(trial, value)
        else:
            study.tell(trial, state=state)
        ran += 1
        done = len([t for t in _real_trials(study) if t.state.is_finished()])
        what = f"ADE@{OBJECTIVE_HORIZON} {value:.4f}" if value is not None else note
        budget = f"/{cfg.trials}" if cfg.trials is not None else ""
        log(f"trial {trial.number} {state.name.lower()} ({done}{budget} done, worker {worker}, "
            f"{(time.perf_counter() - t0) / 60:.2f} min): {what}; {_params_text(trial.params)}")
    return ran


def _worker_main(cfg: SweepConfig, worker: int, deadline: float | None) -> None:
    """Entry point of a spawned worker process."""
    try:
        run_worker(cfg, worker, deadline)
    except ExotrajError as e:
        print(f"exotraj sweep worker {worker}: error: {e}", file=sys.stderr, flush=True)
        raise SystemExit(2)


# -- the sweep ------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What a sweep found: the trials of the study and the best one as a train command/config."""

    study: str
    storage: str
    objective: str
    trials: list[dict]
    best: dict | None
    plots: dict[str, str] = field(default_factory=dict)
    toml_path: str | None = None

    def to_dict(self) -> dict:
        return {"study": self.study, "storage": self.storage, "objective": self.objective, "best": self.best,
                "trials": self.trials, "plots": self.plots, "best_config": self.toml_path}


def run_sweep(cfg: SweepConfig, pruner=None, log=None) -> SweepResult:
    """Run the sweep: ``cfg.jobs`` workers on the study (this process alone when 1, else spawned
    processes, one torch thread each unless ``threads`` says otherwise), then the results."""
    require_optuna()
    if cfg.trials is None and cfg.max_minutes is None:
        raise ConfigError("sweep: give a budget: --trials N and/or --max-minutes M")
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    open_study(cfg, pruner=pruner)  # created once here, before the workers race to create it
    deadline = time.time() + cfg.max_minutes * 60 if cfg.max_minutes is not None else None
    log(f"sweep {cfg.study!r} on {_redact(cfg.storage_url)}: {cfg.model}, "
        f"{len(cfg.space.params)} parameter(s), objective ADE@{OBJECTIVE_HORIZON} on "
        f"{','.join(cfg.val_subjects)}, {cfg.jobs} worker(s)")
    if cfg.jobs == 1:
        run_worker(cfg, 0, deadline, pruner, log)
    else:
        if pruner is not None:
            raise ConfigError("a pruner object applies to one in-process worker (jobs = 1)")
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter each: no forked torch thread pools
        wcfg = cfg if cfg.threads is not None else _replace(cfg, threads=1)
        procs = [ctx.Process(target=_worker_main, args=(wcfg, k, deadline), daemon=False) for k in range(cfg.jobs)]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        bad = [k for k, p in enumerate(procs) if p.exitcode != 0]
        if bad:
            log(f"sweep: worker(s) {bad} stopped with an error (see above)")
    return summarize(cfg, log=log)


def _replace(cfg: SweepConfig, **kw) -> SweepConfig:
    from dataclasses import replace

    return replace(cfg, **kw)


def _redact(url: str) -> str:
    """The storage URL without its password, for printing."""
    if "://" in url and "@" in url.split("://", 1)[1]:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        return f"{scheme}://{cred.split(':')[0]}:***@{host}" if ":" in cred else url
    return url


def _duration_min(t) -> float | None:
    if t.datetime_start is None or t.datetime_complete is None:
        return None
    return (t.datetime_complete - t.datetime_start).total_seconds() / 60


def summarize(cfg: SweepConfig, log=None) -> SweepResult:
    """Results of the study as it stands: the trials, the best one as a ready ``exotraj train``
    command and TOML config (``<out>/best_train.toml``), and Optuna's plots (``<out>/plots``)."""
    require_optuna()
    from optuna.trial import TrialState

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    study = open_study(cfg)
    real = sorted(_real_trials(study), key=lambda t: t.number)
    rows = [{"number": t.number, "params": dict(t.params), "value": t.value, "state": t.state.name,
             "minutes": _duration_min(t), "steps": t.user_attrs.get("steps"),
             "seed_values": t.user_attrs.get("seed_values"), "error": t.user_attrs.get("error")} for t in real]
    done = [t for t in real if t.state == TrialState.COMPLETE and t.value is not None and math.isfinite(t.value)]
    best = None
    out = Path(cfg.out)
    toml_path = None
    if done:
        bt = min(done, key=lambda t: t.value)
        params = _complete_params(cfg, bt.params)
        # the training subjects the trial used, named: a train command without them would train
        # on the validation subjects too
        bcfg = _replace(cfg, train_subjects=tuple(bt.user_attrs.get("train_subjects") or cfg.train_subjects))
        best = {"number": bt.number, "params": dict(bt.params), "value": bt.value,
                "command": train_command(bcfg, params, out / "best")}
        toml_path = str(out / "best_train.toml")
        Path(toml_path).write_text(train_toml(bcfg, params))
    plots = save_plots(study, out / "plots", log) if done else {}
    res = SweepResult(cfg.study, _redact(cfg.storage_url), f"combined ADE@{OBJECTIVE_HORIZON} on "
                      f"{','.join(cfg.val_subjects)} (mean over seeds {list(cfg.seeds)})", rows, best, plots,
                      toml_path)
    (out / "trials.md").write_text(sweep_markdown(res, cfg) + "\n")
    return res


def _complete_params(cfg: SweepConfig, params: dict) -> dict:
    """The trial's parameters in space order (a trial that failed early may lack some)."""
    return {p.name: params[p.name] for p in cfg.space.params if p.name in params}


# -- the best configuration as an exotraj train command / TOML ------------------------------------
def _train_options(cfg: SweepConfig, params: dict, out_dir) -> tuple[list[tuple[str, object]], dict]:
    """``exotraj train`` options (name, value) and the ``--set`` model keys of a parameter set:
    the data, the trial budget, then the searched values."""
    opts: list[tuple[str, object]] = [("model", cfg.model), ("dataset", cfg.dataset)]
    if cfg.root:
        opts.append(("root", str(cfg.root)))
    if cfg.features != DEFAULT_FEATURES:
        opts.append(("features", cfg.features))
    opts.append(("train-subjects", ",".join(cfg.train_subjects) if cfg.train_subjects else None))
    if cfg.test_subjects:
        opts.append(("test-subjects", ",".join(cfg.test_subjects)))
    for name, v in (("split-seed", cfg.split_seed or None), ("preset", None if cfg.preset == "cpu" else cfg.preset),
                    ("obs-steps", cfg.obs_steps), ("max-steps", cfg.max_steps), ("max-minutes", cfg.trial_minutes),
                    ("val-every", cfg.val_every), ("threads", cfg.threads)):
        if v is not None:
            opts.append((name, v))
    model_keys = dict(cfg.fixed)
    for name, v in params.items():
        p = cfg.space.by_name(name)
        if p.target == "set":
            model_keys[p.key] = v
        else:
            opts = [(k, x) for k, x in opts if k != p.flag] + [(p.flag, v)]
    opts.append(("seed", cfg.seeds[0]))
    if out_dir is not None:
        opts.append(("out", str(out_dir)))
    return [(k, v) for k, v in opts if v is not None], model_keys


def _cli_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def train_command(cfg: SweepConfig, params: dict, out_dir) -> str:
    """The ``exotraj train`` command line of a parameter set."""
    opts, keys = _train_options(cfg, params, out_dir)
    parts = ["exotraj", "train"]
    for k, v in opts:
        parts += [f"--{k}", _cli_value(v)]
    for k, v in keys.items():
        parts += ["--set", f"{k}={_cli_value(v)}"]
    return " ".join(shlex.quote(p) for p in parts)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    return json.dumps(str(v))  # a JSON string is a TOML basic string


def train_toml(cfg: SweepConfig, params: dict) -> str:
    """The TOML of a parameter set that ``exotraj train --config FILE`` reads (``--out`` apart)."""
    opts, keys = _train_options(cfg, params, None)
    lines = ["# exotraj train --config this-file --out RUN_DIR (command-line flags override these)"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in opts]
    if keys:
        lines += ["", "[set]"] + [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


# -- tables and plots -----------------------------------------------------------------------------
def sweep_markdown(res: SweepResult, cfg: SweepConfig) -> str:
    """The trials table (Markdown), best first, then the best configuration."""
    names = [p.name for p in cfg.space.params]
    head = ["trial", "state", f"ADE@{OBJECTIVE_HORIZON}"] + names + ["steps", "minutes"]
    lines = [f"Sweep {res.study}: {res.objective}; {len(res.trials)} trial(s).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = sorted(res.trials, key=lambda r: (r["value"] is None or r["state"] != "COMPLETE",
                                              r["value"] if r["value"] is not None else 0.0, r["number"]))
    for r in order:
        vals = [_fmt(r["params"][n]) if n in r["params"] else "" for n in names]
        steps = "/".join(str(s) for s in r["steps"]) if r["steps"] else ""
        value = f"{r['value']:.4f}" if r["value"] is not None else ""
        mins = f"{r['minutes']:.2f}" if r["minutes"] is not None else ""
        lines.append("| " + " | ".join([str(r["number"]), r["state"].lower(), value] + vals + [steps, mins]) + " |")
    if res.best:
        lines += ["", f"Best: trial {res.best['number']}, ADE@{OBJECTIVE_HORIZON} {res.best['value']:.4f}", "",
                  "```sh", res.best["command"], "```"]
        if res.toml_path:
            lines += ["", f"or: exotraj train --config {res.toml_path} --out RUN_DIR"]
    else:
        lines += ["", "No trial completed."]
    return "\n".join(lines)


def save_plots(study, folder: Path, log) -> dict[str, str]:
    """Optuna's optimisation history, parameter importances and parallel coordinates as PNG
    (``optuna.visualization.matplotlib``); a plot that cannot be drawn yet is skipped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as vis

    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, fn in (("optimization_history", vis.plot_optimization_history),
                     ("param_importances", vis.plot_param_importances),
                     ("parallel_coordinate", vis.plot_parallel_coordinate)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the module is marked experimental
                ax = fn(study)
            fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
            fig.set_size_inches(8, 5)
            fig.tight_layout()
            path = folder / f"{name}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            out[name] = str(path)
        except Exception as e:  # noqa: BLE001 - e.g. importances need two finished trials that differ
            log(f"sweep: plot {name} skipped ({type(e).__name__}: {e})")
    return out
