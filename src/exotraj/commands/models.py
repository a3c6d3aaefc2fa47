"""Predictor commands: ``train``, ``evaluate``, ``compare``, ``plot-predictions``, ``ablate``.

They parse and print; the work is done by :mod:`exotraj.models.fit` (training on a split),
:mod:`exotraj.models.evaluate` (a saved run's metrics), :mod:`exotraj.evaluation.compare` (the
comparison and its tables), :mod:`exotraj.evaluation.ablations` and :mod:`exotraj.evaluation.figures`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from exotraj.commands import options as O
from exotraj.errors import ConfigError, ExotrajError
from exotraj.evaluation.compare import DEFAULT_MODELS


def _split(args, P):
    """The split of ``--train-subjects`` / ``--test-subjects`` (no training subjects: every other one)."""
    from exotraj.data.splits import SplitConfig, make_split

    train_subj, test_subj = O.csv_list(args.train_subjects), O.csv_list(args.test_subjects)
    train_subj = train_subj or [s for s in sorted({p.trial.subject for p in P}) if s not in test_subj]
    return make_split(P, train_subj, test_subj or None, SplitConfig(seed=args.split_seed))


def _load(args):
    from exotraj.data.preprocess import load_prepared

    train_subj, test_subj = O.csv_list(args.train_subjects), O.csv_list(args.test_subjects)
    return load_prepared(args.dataset, args.root, args.features, (train_subj + test_subj) if train_subj else None)


def _train_data(args):
    """``(prepared trials, recipe, split, extra record)`` of ``train``: one dataset, or several
    (``--dataset A,B --root RA,RB``, :mod:`exotraj.data.multi`) whose subjects take the
    ``DATASET:SUBJECT`` / ``DATASET:*`` selectors."""
    if "," not in args.dataset:
        P, prep = _load(args)
        # where the data lies, so that fine-tuning can rehearse it (exotraj transfer --rehearsal)
        rec = [{"dataset": args.dataset, "root": args.root, "subjects": sorted({p.trial.subject for p in P})}]
        return P, prep, _split(args, P), {"datasets": rec}
    from exotraj.data.multi import load_multi, parse_datasets
    from exotraj.data.splits import SplitConfig, make_split

    train_sel, test_sel = O.csv_list(args.train_subjects), O.csv_list(args.test_subjects)
    md = load_multi(parse_datasets(args.dataset, args.root), args.features,
                    (train_sel + test_sel) if train_sel else None)
    test_subj = md.resolve(test_sel)
    train_subj = md.resolve(train_sel) or [s for s in sorted({p.trial.subject for p in md.prepared})
                                           if s not in test_subj]
    # several datasets hold fragments shorter than a held-out block: they train, with a warning
    split = make_split(md.prepared, train_subj, test_subj or None,
                       SplitConfig(seed=args.split_seed, short_subjects="train"))
    return md.prepared, md.config, split, {"datasets": md.record()}


def _write_json(obj, path, **kw) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(obj, indent=1, **kw))


# -- train / evaluate -----------------------------------------------------------------------------
def cmd_train(args) -> int:
    from exotraj.models.fit import fit_predictor

    P, prep, split, data_extra = _train_data(args)
    out = Path(args.out)
    model, s = fit_predictor(args.model, P, split, prep, O.fit_recipe(args), out,
                             overrides=O.overrides(args.set), resume=args.resume, extra=data_extra or None)
    print(f"{args.model}: {s['steps']} steps ({s['stopped']}), {s['train_minutes']:.2f} min, "
          f"{s['windows_per_s']:.0f} windows/s, best val MSE {s['best_val']:.4f} at step {s['best_step']}, "
          f"{s['n_parameters']} parameters -> {out / 'model.pt'}")
    return 0


def _evaluate(args, nfes, k_unc=0):
    from exotraj.models.evaluate import evaluate_run

    return evaluate_run(args.run_dir, args.dataset, args.root, O.csv_list(args.subjects), nfes, args.stride, k_unc,
                        args.max_windows)


def cmd_evaluate(args) -> int:
    nfes = O.ints(args.nfe, "--nfe") if args.nfe else None
    _, out = _evaluate(args, nfes, args.uncertainty)
    for nfe in out["nfes"]:
        for set_name, m in out["by_nfe"][str(nfe)].items():
            if not m.get("n_windows"):
                continue
            a = m["ade"]
            print(f"{out['model']} nfe={nfe} {set_name} ({m['n_windows']} windows): ADE combined "
                  f"{a['combined'].get('20', float('nan')):.4f}/{a['combined'].get('40', float('nan')):.4f} "
                  f"angle {a['angle'].get('40', float('nan')):.4f} vel {a['velocity'].get('40', float('nan')):.4f} "
                  f"(T_p 20/40); r2_paper {m['r2_paper']['combined'].get('40', float('nan')):.4f} "
                  f"r2 {m['r2']['combined'].get('40', float('nan')):.4f}; latency median "
                  f"{out['latency_ms_by_nfe'][str(nfe)]['median']:.2f} ms p99 {out['latency_ms_by_nfe'][str(nfe)]['p99']:.2f} ms")
    if "uncertainty" in out:
        for k, u in out["uncertainty"].items():
            g = u["groups"]["combined"]
            print(f"uncertainty ({k}, K={u['k']}): spread {g['mean_spread']:.4f}, Pearson(spread, error) "
                  f"{g['pearson_spread_error']:.3f}, Spearman {g['spearman_spread_error']:.3f}, "
                  f"coverage(2 std) {g['coverage_2std']:.3f}; calibrated 50 % interval covers "
                  f"{g['calibrated_coverage']['50']:.3f}, 95 % covers {g['calibrated_coverage']['95']:.3f}")
    if args.json:
        _write_json(out, args.json)
    return 0


# -- compare --------------------------------------------------------------------------------------
def compare_config(args):
    """The :class:`~exotraj.evaluation.compare.CompareConfig` of ``exotraj compare``'s flags."""
    from exotraj.evaluation.compare import CompareConfig

    return CompareConfig(
        dataset=args.dataset, root=args.root, features=args.features, train_subjects=O.csv_list(args.train_subjects),
        test_subjects=O.csv_list(args.test_subjects), split_seed=args.split_seed, loso=bool(args.loso),
        models=O.csv_list(args.models) or DEFAULT_MODELS, fm_nfes=O.ints(args.fm_nfe, "--fm-nfe"),
        fastfm_nfes=O.ints(args.fastfm_nfe, "--fastfm-nfe"), preset=args.preset, overrides=O.overrides(args.set),
        obs_steps=args.obs_steps, train=O.train_config(args), seeds=O.seed_list(args.seeds, args.seed),
        seed_models=O.csv_list(args.seed_models), jobs=args.jobs, stride=args.stride, max_windows=args.max_windows,
        uncertainty=args.uncertainty, latency_n=args.latency_n, out=args.out, progress=not args.no_progress)


def cmd_compare(args) -> int:
    from exotraj.evaluation.compare import compare_markdown, run_compare

    res = run_compare(compare_config(args), log=lambda s: print(s, file=sys.stderr, flush=True))
    res.command = "exotraj " + " ".join(sys.argv[1:]) if sys.argv and "exotraj" in sys.argv[0] else None
    text = compare_markdown(res)
    print(text)
    if args.json:
        _write_json(res.to_dict(), args.json, default=str)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text + "\n")
    return 0


# -- plot -----------------------------------------------------------------------------------------
def cmd_plot(args) -> int:
    from exotraj.data.preprocess import load_prepared
    from exotraj.evaluation.figures import plot_predictions
    from exotraj.models.registry import load_predictor, read_payload

    payload = read_payload(args.run_dir)
    model = load_predictor(args.run_dir)
    subj = args.trial.split("/")[0] if args.trial else None
    P, _ = load_prepared(args.dataset, args.root, subjects=[subj] if subj else None, preprocess=payload.get("preprocess"))
    keys = [p.trial.key for p in P]
    if args.trial is None:
        p = P[0]
    elif args.trial in keys:
        p = P[keys.index(args.trial)]
    else:
        raise ExotrajError(f"trial {args.trial!r} not found; trials: {', '.join(keys[:20])}{' ...' if len(keys) > 20 else ''}")
    plot_predictions(model, p, args.png, args.start, args.duration, args.every, args.nfe)
    print(f"wrote {args.png}")
    return 0


# -- ablate ---------------------------------------------------------------------------------------
def cmd_ablate_nfe(args) -> int:
    from exotraj.evaluation.ablations import nfe_markdown

    model, out = _evaluate(args, O.ints(args.nfe, "--nfe"))
    if not model.is_flow:
        raise ConfigError(f"{model.name} is not a flow model: NFE does not apply")
    print(nfe_markdown(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


def cmd_ablate_obs(args) -> int:
    from exotraj.evaluation.ablations import obs_steps_ablation, obs_steps_markdown

    steps = O.ints(args.obs_steps_list, "--obs-steps")
    P, prep = _load(args)
    res = obs_steps_ablation(args.model, P, _split(args, P), prep, O.fit_recipe(args), steps, args.out,
                             O.overrides(args.set), args.stride, args.max_windows)
    print(obs_steps_markdown(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


# -- registration ---------------------------------------------------------------------------------
def register(sub) -> None:
    from exotraj.models.registry import PREDICTORS

    p = sub.add_parser("train", help="train a predictor")
    p.add_argument("--model", required=True, choices=list(PREDICTORS))
    O.add_data_args(p, train=True, test=True)
    O.add_budget_args(p)
    p.add_argument("--out", required=True, help="run folder (model.pt, train_log.json)")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    from exotraj.commands.config_file import add_config_arg

    add_config_arg(p)
    g = p.add_argument_group("fine-tuning")
    g.add_argument("--init-from", default=None, metavar="RUN_DIR",
                   help="start from this run's weights (same architecture; another feature list transfers the trunk)")
    g.add_argument("--freeze-encoder", action="store_true", help="with --init-from: train only past the encoder")
    g.add_argument("--refit-normalization", action="store_true",
                   help="with --init-from: normalisation (and the anchored head's linear part) from the new data "
                        "(default: the parent's)")
    g.add_argument("--refit-head-toward-parent", action="store_true",
                   help="with --init-from: refit the anchored head's linear part on the new data, ridge toward "
                        "the parent's (strength chosen on validation)")
    g.add_argument("--l2sp", type=float, default=0.0, metavar="W",
                   help="with --init-from: L2-SP penalty W * ||theta - theta_parent||^2 (default 0: off)")
    O.add_rehearsal_args(g, "with --init-from: ")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="metrics and latency of a trained predictor")
    p.add_argument("run_dir")
    O.add_data_args(p, subjects=True)
    p.add_argument("--nfe", default=None, help="comma-separated NFEs for flow models, e.g. 1,3,10")
    p.add_argument("--uncertainty", type=int, default=0, metavar="K", help="also score K sampled trajectories")
    p.add_argument("--json", default=None)
    O.add_eval_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("compare", help="train and evaluate all predictors on one split (paper Table 2)")
    O.add_data_args(p, train=True, test=True)
    O.add_budget_args(p)
    p.add_argument("--models", default=",".join(DEFAULT_MODELS))
    p.add_argument("--fm-nfe", default="1,3,10")
    p.add_argument("--fastfm-nfe", default="1")
    p.add_argument("--loso", action="store_true", help="leave-one-subject-out folds: mean and spread")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds (default: --seed)")
    p.add_argument("--seed-models", default=None, help="models trained with every seed (default: all); the "
                                                       "others with the first seed only")
    p.add_argument("--jobs", type=int, default=1, help="trainings side by side, each its own process "
                                                       "(with --threads 1: 2 on a 2-core machine)")
    p.add_argument("--uncertainty", type=int, default=0, metavar="K")
    p.add_argument("--latency-n", type=int, default=200)
    p.add_argument("--out", default=None, help="folder for the trained runs")
    p.add_argument("--markdown", default=None)
    p.add_argument("--json", default=None)
    O.add_eval_args(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("plot-predictions", help="predicted vs true trajectories of one trial (PNG)")
    p.add_argument("run_dir")
    O.add_data_args(p)
    p.add_argument("--trial", default=None, help="SUBJECT/NAME (default: the first trial)")
    p.add_argument("--start", type=float, default=5.0, help="seconds")
    p.add_argument("--duration", type=float, default=4.0, help="seconds")
    p.add_argument("--every", type=int, default=40, help="steps between plotted predictions")
    p.add_argument("--nfe", type=int, default=None)
    p.add_argument("--png", required=True)
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("ablate", help="ablations: nfe, obs-steps, usage-steps, horizon, alpha, uv-ratio")
    asub = p.add_subparsers(dest="ablation", metavar="ABLATION")
    from exotraj.commands.ablate import add_ablation_commands

    add_ablation_commands(asub)
    q = asub.add_parser("nfe", help="accuracy and latency of a flow model vs NFE")
    q.add_argument("run_dir")
    O.add_data_args(q, subjects=True)
    q.add_argument("--nfe", default="1,3,10")
    q.add_argument("--json", default=None)
    O.add_eval_args(q)
    q.set_defaults(func=cmd_ablate_nfe)
    q = asub.add_parser("obs-steps", help="train and evaluate at several observation lengths T_o")
    q.add_argument("--model", default="fastfm", choices=list(PREDICTORS))
    O.add_data_args(q, train=True, test=True)
    O.add_budget_args(q)
    q.add_argument("--obs-steps-list", "--lengths", dest="obs_steps_list", default="50,250,500")
    q.add_argument("--out", default=None)
    q.add_argument("--json", default=None)
    O.add_eval_args(q)
    q.set_defaults(func=cmd_ablate_obs)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
