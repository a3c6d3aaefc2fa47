"""``exotraj sweep``: hyperparameter search (Optuna) over a TOML search space.

Parses and prints; the search is :mod:`exotraj.evaluation.sweep`, the space
:mod:`exotraj.evaluation.sweep_space`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from exotraj.commands import options as O


def sweep_config(args):
    """The :class:`~exotraj.evaluation.sweep.SweepConfig` of ``exotraj sweep``'s flags."""
    from exotraj.evaluation.sweep import SweepConfig
    from exotraj.evaluation.sweep_space import load_space

    fixed = O.overrides(args.set)
    space = load_space(args.space, args.model, args.preset, fixed)
    return SweepConfig(
        model=args.model, dataset=args.dataset, root=args.root, features=args.features, space=space,
        train_subjects=tuple(O.csv_list(args.train_subjects)), val_subjects=tuple(O.csv_list(args.val_subjects)),
        test_subjects=tuple(O.csv_list(args.test_subjects)), split_seed=args.split_seed, preset=args.preset,
        fixed=fixed, trials=args.trials, max_minutes=args.max_minutes, seeds=tuple(O.seed_list(args.seeds, 0)),
        jobs=args.jobs, max_steps=args.max_steps, trial_minutes=args.trial_minutes, val_every=args.val_every,
        obs_steps=args.obs_steps, threads=args.threads, stride=args.stride, max_windows=args.max_windows,
        pruner=args.pruner, pruner_startup_trials=args.pruner_startup_trials,
        pruner_warmup_steps=args.pruner_warmup_steps, sampler_seed=args.sampler_seed, storage=args.storage,
        study=args.study, out=args.out)


def cmd_sweep(args) -> int:
    from exotraj.evaluation.sweep import run_sweep, summarize, sweep_markdown

    cfg = sweep_config(args)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    res = summarize(cfg, log=log) if args.summary_only else run_sweep(cfg, log=log)
    text = sweep_markdown(res, cfg)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res.to_dict(), indent=1, default=str))
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text + "\n")
    return 0 if res.best else 1


def register(sub) -> None:
    from exotraj.evaluation.sweep import PRUNERS
    from exotraj.models.registry import PREDICTORS

    p = sub.add_parser("sweep", help="hyperparameter search (Optuna) on a validation subject")
    p.add_argument("--space", required=True, help="search space file (TOML; see configs/sweep_fastfm.toml)")
    p.add_argument("--model", required=True, choices=list(PREDICTORS))
    O.add_data_args(p, train=True, test=True)
    p.add_argument("--val-subjects", required=True,
                   help="comma-separated subjects the objective is scored on (never a test subject)")
    g = p.add_argument_group("search budget and study")
    g.add_argument("--trials", type=int, default=None, help="trials of the study in all (every worker, machine)")
    g.add_argument("--max-minutes", type=float, default=None, help="start no trial after this many minutes")
    g.add_argument("--seeds", default="0", help="comma-separated training seeds per trial (objective: the mean)")
    g.add_argument("--jobs", type=int, default=1,
                   help="worker processes on the study (one torch thread each unless --threads)")
    g.add_argument("--pruner", default="median", choices=PRUNERS, help="prune on the validation curve (median)")
    g.add_argument("--pruner-startup-trials", type=int, default=5, help="trials finished before pruning starts")
    g.add_argument("--pruner-warmup-steps", type=int, default=0, help="training steps before a trial can be pruned")
    g.add_argument("--sampler-seed", type=int, default=None,
                   help="TPE sampler seed, to repeat a sweep (worker k: seed + k; default random: machines "
                        "sharing a study must not all draw the same parameters)")
    g.add_argument("--storage", default=None,
                   help="database URL Optuna accepts, e.g. postgresql://user:pw@host/db (default: SQLite "
                        "<out>/sweep.db)")
    g.add_argument("--study", default="exotraj-sweep", help="study name (shared by every worker on the storage)")
    g.add_argument("--summary-only", action="store_true", help="run no trial: the results of the study so far")
    g = p.add_argument_group("every trial")
    g.add_argument("--preset", default="cpu", choices=("cpu", "paper", "paper-exact"))
    g.add_argument("--max-steps", type=int, default=None)
    g.add_argument("--trial-minutes", type=float, default=None, help="the training budget of one run (minutes)")
    g.add_argument("--val-every", type=int, default=None, help="steps between validation checks (pruning points)")
    g.add_argument("--obs-steps", type=int, default=None)
    g.add_argument("--threads", type=int, default=None, help="torch CPU threads per run")
    g.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="model key every trial sets")
    O.add_eval_args(p)
    p.set_defaults(max_windows=2000)
    p.add_argument("--out", required=True, help="folder: trials/, sweep.db, trials.md, best_train.toml, plots/")
    p.add_argument("--json", default=None, help="results: best {params, value, command} and trials")
    p.add_argument("--markdown", default=None)
    p.set_defaults(func=cmd_sweep)
