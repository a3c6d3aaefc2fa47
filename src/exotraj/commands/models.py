"""Predictor commands: ``train``, ``evaluate``, ``compare``, ``plot-predictions``, ``ablate``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from exotraj.errors import ConfigError, ExotrajError

DEFAULT_MODELS = ("fastfm", "fm", "lstm", "tcn", "transformer", "linear")


# -- option helpers -----------------------------------------------------------------------------
def _csv(s: str | None) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()] if s else []


def _ints(s: str | None, what: str) -> list[int]:
    try:
        out = [int(x) for x in _csv(s)]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated integers, got {s!r}") from None
    if any(v < 1 for v in out):
        raise ConfigError(f"{what}: values must be >= 1, got {s!r}")
    return out


def _value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return v


def _overrides(items: list[str] | None) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip().replace("-", "_")] = _value(v.strip())
    return out


def add_data_args(p: argparse.ArgumentParser, train: bool = False, test: bool = False, subjects: bool = False):
    p.add_argument("--dataset", default="hipexo-kang", help="dataset reader name (default hipexo-kang)")
    p.add_argument("--root", default=None, help="dataset folder")
    p.add_argument("--features", default="kang-1imu", help="feature preset (default kang-1imu)")
    if train:
        p.add_argument("--train-subjects", default=None, help="comma-separated training subjects")
    if test:
        p.add_argument("--test-subjects", default=None, help="comma-separated cross-subject test subjects")
    if subjects:
        p.add_argument("--subjects", default=None, help="comma-separated subjects to evaluate on")
    p.add_argument("--split-seed", type=int, default=0, help="seed of the InDist/validation blocks")


def add_budget_args(p: argparse.ArgumentParser):
    g = p.add_argument_group("training budget")
    g.add_argument("--preset", default="cpu", choices=("cpu", "paper", "paper-exact"),
                   help="model sizes: cpu (default), paper, paper-exact (the paper's formulation: absolute "
                        "outputs, v-prediction; flow models only)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--max-steps", type=int, default=None)
    g.add_argument("--max-minutes", type=float, default=None)
    g.add_argument("--batch-size", type=int, default=None)
    g.add_argument("--lr", type=float, default=None)
    g.add_argument("--weight-decay", type=float, default=None)
    g.add_argument("--warmup-steps", type=int, default=None)
    g.add_argument("--val-every", type=int, default=None)
    g.add_argument("--patience", type=int, default=None)
    g.add_argument("--offset-aug", type=float, default=None, help="std (rad) of random angle offsets per window")
    g.add_argument("--amplitude-aug", type=float, default=None,
                   help="scale hip angles/velocities (inputs and labels) by a factor in [1-a, 1+a] per window")
    g.add_argument("--time-warp-aug", type=float, default=None,
                   help="slow windows down by a factor in [1-w, 1] (inputs and labels, per-second channels scaled)")
    g.add_argument("--ema", type=float, default=None, help="weight EMA decay (0 = off)")
    g.add_argument("--obs-steps", type=int, default=None, help="T_o (default from Timing: 250)")
    g.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="model config override, e.g. --set t_in=encoder --set patch=5 (repeatable)")
    g.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: number of cores)")
    g.add_argument("--no-progress", action="store_true")


def train_config(args, **base):
    from exotraj.models.train import TrainConfig

    d = dict(base)
    for a, k in (("max_steps", "max_steps"), ("max_minutes", "max_minutes"), ("batch_size", "batch_size"),
                 ("lr", "lr"), ("weight_decay", "weight_decay"), ("warmup_steps", "warmup_steps"),
                 ("val_every", "val_every"), ("patience", "patience"), ("offset_aug", "offset_aug_rad"),
                 ("amplitude_aug", "amplitude_aug"), ("time_warp_aug", "time_warp_aug"), ("ema", "ema"),
                 ("threads", "num_threads")):
        v = getattr(args, a, None)
        if v is not None:
            d[k] = v
    d["seed"] = args.seed
    return TrainConfig(**d)


def load_prepared(dataset: str, root, features: str = "kang-1imu", subjects=None, preprocess=None):
    from exotraj.data.preprocess import PreprocessConfig, prepare_all
    from exotraj.data.readers import load_dataset

    cfg = PreprocessConfig.from_dict(preprocess) if preprocess else PreprocessConfig(features=features)
    trials = load_dataset(dataset, root, subjects or None)
    return prepare_all(trials, cfg), cfg


def _subjects_of(P) -> list[str]:
    return sorted({p.trial.subject for p in P})


def _timing(obs_steps: int | None):
    from exotraj.timing import Timing

    return Timing() if obs_steps is None else Timing(obs_steps=obs_steps)


# -- the building blocks of train / compare -------------------------------------------------------
def fit_one(name: str, P, split, prep_cfg, args, out_dir: Path | None, timing=None, overrides=None,
            resume: bool = False, extra: dict | None = None, log=None):
    """Train predictor ``name`` on ``split``; returns (model, summary)."""
    from exotraj.data.windows import WindowSet
    from exotraj.models.registry import build_predictor
    from exotraj.models.train import fit_normalizer, seed_everything, train_predictor

    timing = timing or _timing(getattr(args, "obs_steps", None))
    init = getattr(args, "init_from", None)
    if init:  # fine-tuning: the parent's architecture and timing (models/finetune.py)
        from exotraj.models.finetune import parent_config

        _, _, pconf, ptiming = parent_config(init, name)
        timing = ptiming if getattr(args, "obs_steps", None) is None else timing
        overrides = dict(pconf, **(overrides or {}))
    tcfg = train_config(args)
    train_ws = WindowSet(P, split.train, timing, stride=1)
    val_ws = WindowSet(P, split.val, timing, stride=5)
    if len(train_ws) == 0:
        raise ExotrajError(f"no training windows of length T_o + T_p = {timing.obs_steps + timing.pred_steps}")
    seed_everything(tcfg.seed)
    model = build_predictor(name, args.preset, timing, prep_cfg.feature_names, fit_normalizer(train_ws),
                            **(overrides or {}))
    if init:
        from exotraj.models.finetune import init_from

        extra = dict(extra or {}, parent=init_from(model, init, freeze_encoder=getattr(args, "freeze_encoder", False),
                                                   refit_normalization=getattr(args, "refit_normalization", False)))
    ex = {"preprocess": prep_cfg.to_dict(), "dataset": getattr(args, "dataset", None),
          "train_subjects": list(split.train_subjects), "split_seed": getattr(args, "split_seed", 0),
          "test_subjects": sorted({P[s.trial].trial.subject for s in split.test.get("crosssub", [])}),
          "split_segments": split_record(P, split)}
    ex.update(extra or {})
    summary = train_predictor(model, train_ws, val_ws, tcfg, out_dir, extra=ex, resume=resume,
                              progress=not getattr(args, "no_progress", False), log=log, start_eval=bool(init))
    if model.is_flow and len(val_ws):
        from exotraj.models.evaluate import calibrate_spread
        from exotraj.models.registry import update_saved

        cal = calibrate_spread(model, val_ws, k=8, max_windows=1000)
        summary["spread_calibration"] = cal
        if out_dir is not None:
            update_saved(out_dir, model, {"spread_calibration": cal})
    return model, summary


def split_record(P, split) -> dict:
    """The split's segments by trial key, saved with the model and checked at evaluation."""
    def rec(segs):
        return [[P[s.trial].trial.key, int(s.start), int(s.stop)] for s in segs]

    return {"train": rec(split.train), "val": rec(split.val), "indist": rec(split.test.get("indist", []))}


def check_split(P, split, saved: dict | None, where: str) -> None:
    """Refuse an InDist evaluation whose rebuilt split differs from the one the model trained on."""
    if not saved:
        return
    now = split_record(P, split)
    for part in ("train", "val", "indist"):
        if sorted(map(tuple, now[part])) != sorted(map(tuple, saved.get(part, []))):
            raise ExotrajError(f"{where}: the {part} segments rebuilt from the split seed differ from those saved "
                               f"with the model (other data or another exotraj version?): InDist results would "
                               f"score windows the model trained on; pass --subjects to evaluate on named subjects")


def eval_sets(model, P, sets: dict, nfes: list[int], stride: int, k_unc: int = 0, max_windows=None,
              latency_n: int = 200) -> dict:
    """Metrics per set and NFE (zero noise), batch-1 latency per NFE, optional uncertainty."""
    from exotraj.data.windows import WindowSet
    from exotraj.models.evaluate import evaluate_windows, latency, uncertainty

    out = {"by_nfe": {}, "latency_ms": {}, "stride": stride}
    wss = {k: WindowSet(P, segs, model.timing, stride=stride) for k, segs in sets.items() if segs}
    for nfe in nfes:
        out["by_nfe"][str(nfe)] = {k: evaluate_windows(model, ws, nfe=nfe, max_windows=max_windows)
                                   for k, ws in wss.items()}
        out["latency_ms"][str(nfe)] = latency(model, nfe=nfe, n=latency_n)
    if k_unc and model.is_flow and wss:
        key = "crosssub" if "crosssub" in wss else next(iter(wss))
        out["uncertainty"] = {key: uncertainty(model, wss[key], k=k_unc, nfe=nfes[0])}
    return out


# -- train ----------------------------------------------------------------------------------------
def cmd_train(args) -> int:
    from exotraj.data.splits import SplitConfig, make_split

    train_subj = _csv(args.train_subjects)
    test_subj = _csv(args.test_subjects)
    P, prep = load_prepared(args.dataset, args.root, args.features, (train_subj + test_subj) if train_subj else None)
    if not train_subj:
        train_subj = [s for s in _subjects_of(P) if s not in test_subj]
    split = make_split(P, train_subj, test_subj or None, SplitConfig(seed=args.split_seed))
    out = Path(args.out)
    model, s = fit_one(args.model, P, split, prep, args, out, overrides=_overrides(args.set), resume=args.resume)
    print(f"{args.model}: {s['steps']} steps ({s['stopped']}), {s['train_minutes']:.2f} min, "
          f"{s['windows_per_s']:.0f} windows/s, best val MSE {s['best_val']:.4f} at step {s['best_step']}, "
          f"{s['n_parameters']} parameters -> {out / 'model.pt'}")
    return 0


# -- evaluate -------------------------------------------------------------------------------------
def _primary(res: dict, nfe: int) -> dict:
    sets = res["by_nfe"][str(nfe)]
    key = "crosssub" if "crosssub" in sets else ("subjects" if "subjects" in sets else next(iter(sets)))
    return key, sets[key]


def run_evaluate(run_dir, dataset, root, subjects, nfes, stride, k_unc=0, max_windows=None):
    from exotraj.data.splits import SplitConfig, make_split
    from exotraj.data.windows import Segment
    from exotraj.models.registry import load_predictor, read_payload

    payload = read_payload(run_dir)
    model = load_predictor(run_dir)
    extra = payload.get("extra") or {}
    prep = payload.get("preprocess")
    if subjects:
        P, _ = load_prepared(dataset, root, subjects=subjects, preprocess=prep)
        sets = {"subjects": [Segment(i, 0, len(p)) for i, p in enumerate(P)]}
    else:
        train_subj, test_subj = extra.get("train_subjects") or [], extra.get("test_subjects") or []
        if not train_subj:
            raise ConfigError(f"{run_dir}: no saved training subjects; pass --subjects")
        P, _ = load_prepared(dataset, root, subjects=train_subj + test_subj, preprocess=prep)
        split = make_split(P, train_subj, test_subj or None, SplitConfig(seed=extra.get("split_seed", 0)))
        check_split(P, split, extra.get("split_segments"), str(run_dir))
        sets = dict(split.test)
        subjects = test_subj or train_subj
    nfes = nfes or [model.nfe]
    if not model.is_flow:
        nfes = [nfes[0]]
    res = eval_sets(model, P, sets, nfes, stride, k_unc, max_windows)
    key, prim = _primary(res, nfes[0])
    out = {"model": model.name, "preset": model.preset, "run_dir": str(run_dir), "nfe": nfes[0], "nfes": nfes,
           "subjects": list(subjects), "set": key, "ade": prim["ade"], "ade_per_step": prim["ade_per_step"],
           "r2_paper": prim["r2_paper"],
           "r2": prim["r2"], "latency_ms": res["latency_ms"][str(nfes[0])], "window_stride": stride,
           "latency_ms_by_nfe": res["latency_ms"], **{k: v for k, v in res.items() if k != "latency_ms"}}
    return model, out


def cmd_evaluate(args) -> int:
    nfes = _ints(args.nfe, "--nfe") if args.nfe else None
    _, out = run_evaluate(args.run_dir, args.dataset, args.root, _csv(args.subjects), nfes, args.stride,
                          args.uncertainty, args.max_windows)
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
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


# -- compare --------------------------------------------------------------------------------------
def _f(x, nd=4):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _run_label(r: dict) -> str:
    return r["model"] if r.get("seed") is None else f"{r['model']} (seed {r['seed']})"


def table_rows(results: list[dict]) -> list[dict]:
    """One row per (model, NFE) from compare results."""
    rows = []
    for r in results:
        for nfe in r["nfes"]:
            sets = r["by_nfe"][str(nfe)]
            row = {"model": _run_label(r), "nfe": nfe if r["is_flow"] else None, "latency_ms": r["latency_ms"][str(nfe)],
                   "train_minutes": r["train"]["train_minutes"], "steps": r["train"]["steps"],
                   "n_parameters": r["train"]["n_parameters"]}
            for s in ("indist", "crosssub"):
                if s in sets and sets[s].get("n_windows"):
                    row[s] = {k: sets[s][k] for k in ("ade", "r2_paper", "r2", "n_windows")}
            rows.append(row)
    return rows


def markdown_table(rows: list[dict], loso: bool = False) -> str:
    def g(row, s, key, grp, h):
        try:
            return row[s][key][grp][h]
        except KeyError:
            return None

    hdr = ("| Method | NFE | InDist ADE (T_p=20) | InDist R²ₚ % | InDist ADE (T_p=40) | InDist R²ₚ % | "
           "CrossSub ADE (T_p=20) | CrossSub R²ₚ % | CrossSub ADE (T_p=40) | CrossSub R²ₚ % | Time (ms) | train min |")
    lines = [hdr, "|" + "---|" * 12]
    for r in rows:
        cells = [r["model"], str(r["nfe"] or "—")]
        for s in ("indist", "crosssub"):
            for h in ("20", "40"):
                cells.append(_f(g(r, s, "ade", "combined", h)))
                rp = g(r, s, "r2_paper", "combined", h)
                cells.append(_f(None if rp is None else 100 * rp, 2))
        cells += [_f(r["latency_ms"]["median"], 2), _f(r["train_minutes"], 1)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_groups(rows: list[dict], s: str = "crosssub") -> str:
    lines = [f"| Method | NFE | angle ADE 20 | angle ADE 40 | velocity ADE 20 | velocity ADE 40 | "
             f"r2 angle 40 | r2 velocity 40 | R²ₚ angle 40 | R²ₚ velocity 40 |", "|" + "---|" * 10]
    for r in rows:
        if s not in r:
            continue
        m = r[s]
        lines.append("| " + " | ".join([r["model"], str(r["nfe"] or "—"),
                                         _f(m["ade"]["angle"].get("20")), _f(m["ade"]["angle"].get("40")),
                                         _f(m["ade"]["velocity"].get("20")), _f(m["ade"]["velocity"].get("40")),
                                         _f(m["r2"]["angle"].get("40"), 3), _f(m["r2"]["velocity"].get("40"), 3),
                                         _f(m["r2_paper"]["angle"].get("40"), 3),
                                         _f(m["r2_paper"]["velocity"].get("40"), 3)]) + " |")
    return "\n".join(lines)


def run_compare(args, log=print) -> dict:
    from exotraj.data.splits import SplitConfig, loso_splits, make_split

    models = _csv(args.models) or list(DEFAULT_MODELS)
    fm_nfes = _ints(args.fm_nfe, "--fm-nfe")
    fast_nfes = _ints(args.fastfm_nfe, "--fastfm-nfe")
    train_subj, test_subj = _csv(args.train_subjects), _csv(args.test_subjects)
    P, prep = load_prepared(args.dataset, args.root, args.features, (train_subj + test_subj) if train_subj else None)
    scfg = SplitConfig(seed=args.split_seed)
    if args.loso:
        splits = loso_splits(P, scfg)
    else:
        if not test_subj:
            raise ConfigError("compare needs --test-subjects (or --loso)")
        train_subj = train_subj or [s for s in _subjects_of(P) if s not in test_subj]
        splits = [make_split(P, train_subj, test_subj, scfg, name="crosssub")]
    overrides = _overrides(args.set)
    unused = [k for k in overrides if not any(_accepts(n, k) for n in models)]
    if unused:
        raise ConfigError(f"--set: option(s) {unused} apply to none of the models {models}")
    out_root = Path(args.out) if args.out else None
    seeds = _seed_list(getattr(args, "seeds", None), args.seed)
    seed_models = _csv(getattr(args, "seed_models", None)) or models
    jobs = max(1, int(getattr(args, "jobs", 1) or 1))
    if jobs > 1 and out_root is None:
        raise ConfigError("compare --jobs N trains in separate processes and needs --out for their run folders")
    folds = []
    t0 = time.time()
    for split in splits:
        plan = [(name, seed) for name in models for seed in (seeds if name in seed_models else seeds[:1])]
        ov_of = {name: {k: v for k, v in overrides.items() if _accepts(name, k)} for name in models}

        def run_dir_of(name, seed):
            if out_root is None:
                return None
            return out_root / split.name / (name if len(seeds) == 1 else f"{name}_s{seed}")

        if jobs > 1:
            _train_side_by_side(args, split, P, plan, ov_of, run_dir_of, jobs, log, t0)
        results = []
        for name, seed in plan:
            run_dir = run_dir_of(name, seed)
            if jobs > 1:
                from exotraj.models.registry import load_predictor

                model = load_predictor(run_dir)
                summ = json.loads((run_dir / "train_log.json").read_text())
            else:
                args.seed = seed
                model, summ = fit_one(name, P, split, prep, args, run_dir, overrides=ov_of[name], log=log)
            nfes = (fm_nfes if name == "fm" else fast_nfes) if model.is_flow else [1]
            ev = eval_sets(model, P, split.test, nfes, args.stride, args.uncertainty if model.is_flow else 0,
                           args.max_windows, latency_n=args.latency_n)
            summ = {k: v for k, v in summ.items() if k != "history"}
            results.append({"model": name, "seed": seed, "is_flow": model.is_flow, "nfes": nfes, "train": summ, **ev})
            log(f"[{time.time() - t0:6.0f}s] {split.name} {name} seed {seed}: {summ['steps']} steps in "
                f"{summ['train_minutes']:.1f} min; crosssub ADE(40) "
                + ", ".join(f"nfe{n}={ev['by_nfe'][str(n)].get('crosssub', {}).get('ade', {}).get('combined', {}).get('40', float('nan')):.4f}"
                            for n in nfes))
        folds.append({"split": split.name, "train_subjects": split.train_subjects,
                      "test_subjects": sorted({P[s.trial].trial.subject for s in split.test.get("crosssub", [])}),
                      "results": results, "rows": table_rows(results), "seed_summary": seed_summary(results)})
    return {"folds": folds, "models": models, "loso": bool(args.loso), "dataset": args.dataset,
            "preset": args.preset, "window_stride": args.stride, "wall_minutes": (time.time() - t0) / 60,
            "seeds": seeds, "seed_models": seed_models, "features": args.features,
            "train_config": train_config(args).to_dict(), "overrides": overrides}


def _seed_list(spec: str | None, default: int) -> list[int]:
    if not spec:
        return [default]
    try:
        return [int(x) for x in _csv(spec)]
    except ValueError:
        raise ConfigError(f"--seeds: expected comma-separated integers, got {spec!r}") from None


#: budget flags forwarded to the side-by-side training processes: (flag, attribute)
_BUDGET_FLAGS = (("--max-steps", "max_steps"), ("--max-minutes", "max_minutes"), ("--batch-size", "batch_size"),
                 ("--lr", "lr"), ("--weight-decay", "weight_decay"), ("--warmup-steps", "warmup_steps"),
                 ("--val-every", "val_every"), ("--patience", "patience"), ("--offset-aug", "offset_aug"),
                 ("--amplitude-aug", "amplitude_aug"), ("--time-warp-aug", "time_warp_aug"), ("--ema", "ema"),
                 ("--obs-steps", "obs_steps"))


def _train_side_by_side(args, split, P, plan, ov_of, run_dir_of, jobs, log, t0) -> None:
    """Train the plan's runs as separate ``exotraj train`` processes, ``jobs`` at a time, each with
    one torch thread (on a small machine two single-thread runs beat one two-thread run)."""
    import subprocess
    from concurrent.futures import ThreadPoolExecutor

    test = sorted({P[s.trial].trial.subject for s in split.test.get("crosssub", [])})

    def argv(name, seed):
        a = [sys.executable, "-m", "exotraj.cli", "train", "--model", name, "--dataset", args.dataset,
             "--features", args.features, "--split-seed", str(args.split_seed), "--train-subjects",
             ",".join(split.train_subjects), "--preset", args.preset, "--seed", str(seed), "--no-progress",
             "--threads", str(args.threads or 1), "--out", str(run_dir_of(name, seed))]
        if args.root:
            a += ["--root", str(args.root)]
        if test:
            a += ["--test-subjects", ",".join(test)]
        for flag, attr in _BUDGET_FLAGS:
            v = getattr(args, attr, None)
            if v is not None:
                a += [flag, str(v)]
        for k, v in ov_of[name].items():
            a += ["--set", f"{k}={v}"]
        return a

    def one(item):
        name, seed = item
        rd = run_dir_of(name, seed)
        rd.mkdir(parents=True, exist_ok=True)
        with open(rd / "train.log", "w") as f:
            rc = subprocess.run(argv(name, seed), stdout=f, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            tail = (rd / "train.log").read_text()[-600:]
            raise ExotrajError(f"training {name} (seed {seed}) failed with exit code {rc}; {rd / 'train.log'}:\n{tail}")
        log(f"[{time.time() - t0:6.0f}s] {split.name} {name} seed {seed}: trained -> {rd}")

    with ThreadPoolExecutor(max_workers=jobs) as ex:
        list(ex.map(one, plan))


def seed_summary(results: list[dict]) -> list[dict]:
    """Mean and spread (sample std) over seeds of the main figures per (model, NFE) and test set."""
    acc: dict = {}
    for r in results:
        for nfe in r["nfes"]:
            for set_name, m in r["by_nfe"][str(nfe)].items():
                if not m.get("n_windows"):
                    continue
                key = (r["model"], nfe if r["is_flow"] else None, set_name)
                acc.setdefault(key, []).append({
                    "combined_40": m["ade"]["combined"]["40"], "angle_40": m["ade"]["angle"]["40"],
                    "velocity_40": m["ade"]["velocity"]["40"], "angle_step1": m["ade_per_step"]["angle"][0],
                    "combined_20": m["ade"]["combined"]["20"]})
    out = []
    for (model, nfe, set_name), lst in acc.items():
        row = {"model": model, "nfe": nfe, "set": set_name, "seeds": len(lst)}
        for k in lst[0]:
            v = np.array([x[k] for x in lst])
            row[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                      "values": v.round(5).tolist()}
        out.append(row)
    return out


def markdown_seed_table(summary: list[dict], set_name: str = "crosssub") -> str:
    lines = ["| Method | NFE | seeds | combined ADE 20 | combined ADE 40 | angle ADE 40 (rad) | velocity ADE 40 (rad/s) "
             "| angle error step 1 (rad) |", "|---|---|---|---|---|---|---|---|"]
    rows = sorted((r for r in summary if r["set"] == set_name), key=lambda r: r["combined_40"]["mean"])
    for r in rows:
        def ms(k, nd=4):
            return f"{r[k]['mean']:.{nd}f} ± {r[k]['std']:.{nd}f}" if r["seeds"] > 1 else f"{r[k]['mean']:.{nd}f}"
        lines.append(f"| {r['model']} | {r['nfe'] or '—'} | {r['seeds']} | {ms('combined_20')} | {ms('combined_40')} | "
                     f"{ms('angle_40')} | {ms('velocity_40')} | {ms('angle_step1')} |")
    return "\n".join(lines)


def markdown_budget(results: list[dict]) -> str:
    """What each run got and did: steps, what stopped it, minutes, speed, size, gradient clipping."""
    lines = ["| run | steps | stopped by | train min | windows/s | parameters | best val MSE | grad norm median "
             "| clipped |", "|" + "---|" * 9]
    for r in results:
        t = r["train"]
        g = t.get("grad_norm") or {}
        clipped = g.get("clipped_fraction")
        lines.append(f"| {_run_label(r)} | {t['steps']} | {t['stopped']} | {_f(t['train_minutes'], 1)} | "
                     f"{_f(t.get('windows_per_s'), 0)} | {t['n_parameters']:,} | {_f(t.get('best_val'))} | "
                     f"{_f(g.get('median'), 2)} | {'—' if clipped is None else f'{100 * clipped:.0f} %'} |")
    return "\n".join(lines)


def markdown_uncertainty(results: list[dict]) -> str:
    """Coverage of the sampled spread (raw and calibrated) per flow run, combined channels; "" when
    no run sampled."""
    lines = ["| run | NFE | raw coverage mean ± 2 std | calibrated 50 % interval covers | calibrated 95 % interval "
             "covers | Spearman(spread, error) | spread scale (angle l, r, vel l, r) |", "|" + "---|" * 7]
    for r in results:
        for set_name, u in (r.get("uncertainty") or {}).items():
            if not u.get("available"):
                continue
            c = u["groups"]["combined"]
            cal = c.get("calibrated_coverage") or {}
            lines.append(f"| {_run_label(r)} | {u['nfe']} | {_f(c['coverage_2std'], 3)} | {_f(cal.get('50'), 3)} | "
                         f"{_f(cal.get('95'), 3)} | {_f(c['spearman_spread_error'], 3)} | "
                         f"{', '.join(f'{x:.1f}' for x in c['spread_scale'])} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def markdown_loso_folds(res: dict, metric=("ade", "combined", "40")) -> str:
    """Per held-out subject, the CrossSub figure of every (model, NFE) of a LOSO compare."""
    m, g, h = metric
    cols: list[str] = []
    cells: dict = {}
    for fold in res["folds"]:
        held = ",".join(fold["test_subjects"])
        for r in fold["rows"]:
            if "crosssub" not in r:
                continue
            name = r["model"] if r["nfe"] is None else f"{r['model']} NFE {r['nfe']}"
            if name not in cols:
                cols.append(name)
            cells[(held, name)] = r["crosssub"][m][g].get(h)
    folds = [",".join(f["test_subjects"]) for f in res["folds"]]
    lines = ["| held-out subject | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for held in folds:
        lines.append(f"| {held} | " + " | ".join(_f(cells.get((held, c))) for c in cols) + " |")
    return "\n".join(lines)


def _accepts(name: str, key: str) -> bool:
    from dataclasses import fields

    from exotraj.models.registry import CONFIGS

    return key in {f.name for f in fields(CONFIGS[name])} and not (name == "fm" and key == "alpha")


def loso_summary(res: dict) -> list[dict]:
    """Mean and spread (std over folds) of the CrossSub metrics per (model, NFE)."""
    acc: dict = {}
    for fold in res["folds"]:
        for r in fold["rows"]:
            if "crosssub" not in r:
                continue
            key = (r["model"], r["nfe"])
            acc.setdefault(key, []).append(r["crosssub"])
    out = []
    for (m, nfe), lst in acc.items():
        row = {"model": m, "nfe": nfe, "folds": len(lst)}
        for metric in ("ade", "r2_paper", "r2"):
            for grp in ("angle", "velocity", "combined"):
                for h in lst[0][metric][grp]:
                    v = np.array([x[metric][grp][h] for x in lst])
                    row[f"{metric}.{grp}.{h}"] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
        out.append(row)
    return out


def cmd_compare(args) -> int:
    res = run_compare(args, log=lambda s: print(s, file=sys.stderr, flush=True))
    cmdline = "exotraj " + " ".join(sys.argv[1:]) if sys.argv and "exotraj" in sys.argv[0] else None
    res["command"] = cmdline
    parts = []
    if res["loso"]:
        summ = loso_summary(res)
        res["loso_summary"] = summ
        lines = ["| Method | NFE | folds | CrossSub ADE 20 (mean ± std) | CrossSub ADE 40 (mean ± std) | R²ₚ 40 % |",
                 "|---|---|---|---|---|---|"]
        for r in summ:
            a20, a40, rp = r["ade.combined.20"], r.get("ade.combined.40", r["ade.combined.20"]), r.get(
                "r2_paper.combined.40", r["r2_paper.combined.20"])
            lines.append(f"| {r['model']} | {r['nfe'] or '—'} | {r['folds']} | {a20['mean']:.4f} ± {a20['std']:.4f} | "
                         f"{a40['mean']:.4f} ± {a40['std']:.4f} | {100 * rp['mean']:.2f} ± {100 * rp['std']:.2f} |")
        parts.append("\n".join(lines))
        parts.append("CrossSub combined ADE 40 per fold:\n\n" + markdown_loso_folds(res))
    else:
        rows = res["folds"][0]["rows"]
        parts.append("CrossSub, mean ± std over seeds (sorted by combined ADE 40):\n\n"
                     + markdown_seed_table(res["folds"][0]["seed_summary"], "crosssub"))
        parts.append("InDist, mean ± std over seeds:\n\n" + markdown_seed_table(res["folds"][0]["seed_summary"], "indist"))
        parts.append("Every run:\n\n" + markdown_table(rows))
        parts.append("CrossSub by channel group:\n\n" + markdown_groups(rows))
        parts.append("Budget and training of every run:\n\n" + markdown_budget(res["folds"][0]["results"]))
        unc = markdown_uncertainty(res["folds"][0]["results"])
        if unc:
            parts.append("Uncertainty (flow models, sampled trajectories):\n\n" + unc)
    text = "\n\n".join(parts)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1, default=str))
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text + "\n")
    return 0


# -- plot -----------------------------------------------------------------------------------------
def cmd_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from exotraj.data.channels import TARGET_CHANNELS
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
    fs = p.trial.sample_rate_hz
    T_o, T_p = model.obs_steps, model.pred_steps
    s0 = max(T_o - 1, int(args.start * fs))
    s1 = min(len(p) - T_p - 1, s0 + int(args.duration * fs))
    if s1 <= s0:
        raise ExotrajError(f"{p.trial.key}: too short for a {args.duration} s plot from {args.start} s")
    ends = np.arange(s0, s1, args.every)
    obs = np.stack([p.features[e - T_o + 1:e + 1] for e in ends])
    pred = model.predict(obs, nfe=args.nfe)
    t = np.arange(len(p)) / fs
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    for j, ax in enumerate(axes):
        sl = slice(s0, s1 + T_p)
        ax.plot(t[sl], p.targets[sl, j], "k-", lw=1.2, label="true")
        for i, e in enumerate(ends):
            ax.plot(t[e + 1:e + 1 + T_p], pred[i, :, j], "-", color="tab:red", lw=1, alpha=0.8,
                    label="predicted" if i == 0 else None)
        ax.set_ylabel(TARGET_CHANNELS[j].replace("hip_flexion_", ""), fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{model.name} (nfe={args.nfe or model.nfe}) on {p.trial.key}: a {T_p}-step prediction every {args.every} steps")
    fig.tight_layout()
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    plt.close(fig)
    print(f"wrote {args.png}")
    return 0


# -- ablate ---------------------------------------------------------------------------------------
def cmd_ablate_nfe(args) -> int:
    nfes = _ints(args.nfe, "--nfe")
    model, out = run_evaluate(args.run_dir, args.dataset, args.root, _csv(args.subjects), nfes, args.stride,
                              0, args.max_windows)
    if not model.is_flow:
        raise ConfigError(f"{model.name} is not a flow model: NFE does not apply")
    lines = ["| NFE | set | ADE 20 | ADE 40 | R²ₚ 40 % | latency median ms | p99 ms |", "|---|---|---|---|---|---|---|"]
    for n in nfes:
        for s, m in out["by_nfe"][str(n)].items():
            if m.get("n_windows"):
                lat = out["latency_ms_by_nfe"][str(n)]
                lines.append(f"| {n} | {s} | {m['ade']['combined']['20']:.4f} | {m['ade']['combined']['40']:.4f} | "
                             f"{100 * m['r2_paper']['combined']['40']:.2f} | {lat['median']:.2f} | {lat['p99']:.2f} |")
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


def cmd_ablate_obs(args) -> int:
    from exotraj.data.splits import SplitConfig, make_split

    steps = _ints(args.obs_steps_list, "--obs-steps")
    train_subj, test_subj = _csv(args.train_subjects), _csv(args.test_subjects)
    P, prep = load_prepared(args.dataset, args.root, args.features, (train_subj + test_subj) if train_subj else None)
    train_subj = train_subj or [s for s in _subjects_of(P) if s not in test_subj]
    split = make_split(P, train_subj, test_subj or None, SplitConfig(seed=args.split_seed))
    res = []
    lines = ["| T_o | set | ADE 20 | ADE 40 | R²ₚ 40 % | latency ms | train min |", "|---|---|---|---|---|---|---|"]
    for n in steps:
        run_dir = Path(args.out) / f"obs{n}" if args.out else None
        model, summ = fit_one(args.model, P, split, prep, args, run_dir, timing=_timing(n), overrides=_overrides(args.set))
        ev = eval_sets(model, P, split.test, [model.nfe], args.stride, 0, args.max_windows)
        res.append({"obs_steps": n, "train": {k: v for k, v in summ.items() if k != "history"}, **ev})
        for s, m in ev["by_nfe"][str(model.nfe)].items():
            if m.get("n_windows"):
                lines.append(f"| {n} | {s} | {m['ade']['combined']['20']:.4f} | {m['ade']['combined']['40']:.4f} | "
                             f"{100 * m['r2_paper']['combined']['40']:.2f} | {ev['latency_ms'][str(model.nfe)]['median']:.2f} | "
                             f"{summ['train_minutes']:.1f} |")
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps({"model": args.model, "results": res}, indent=1))
    return 0


# -- registration ---------------------------------------------------------------------------------
def register(sub) -> None:
    from exotraj.models.registry import PREDICTORS

    p = sub.add_parser("train", help="train a predictor")
    p.add_argument("--model", required=True, choices=list(PREDICTORS))
    add_data_args(p, train=True, test=True)
    add_budget_args(p)
    p.add_argument("--out", required=True, help="run folder (model.pt, train_log.json)")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    g = p.add_argument_group("fine-tuning")
    g.add_argument("--init-from", default=None, metavar="RUN_DIR",
                   help="start from this run's weights (same architecture; another feature list transfers the trunk)")
    g.add_argument("--freeze-encoder", action="store_true", help="with --init-from: train only past the encoder")
    g.add_argument("--refit-normalization", action="store_true",
                   help="with --init-from: normalisation (and the anchored head's linear part) from the new data "
                        "(default: the parent's)")
    p.set_defaults(func=cmd_train)

    def eval_opts(q):
        q.add_argument("--stride", type=int, default=10, help="test window stride (default 10)")
        q.add_argument("--max-windows", type=int, default=None, help="cap on test windows per set (evenly spaced)")

    p = sub.add_parser("evaluate", help="metrics and latency of a trained predictor")
    p.add_argument("run_dir")
    add_data_args(p, subjects=True)
    p.add_argument("--nfe", default=None, help="comma-separated NFEs for flow models, e.g. 1,3,10")
    p.add_argument("--uncertainty", type=int, default=0, metavar="K", help="also score K sampled trajectories")
    p.add_argument("--json", default=None)
    eval_opts(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("compare", help="train and evaluate all predictors on one split (paper Table 2)")
    add_data_args(p, train=True, test=True)
    add_budget_args(p)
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
    eval_opts(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("plot-predictions", help="predicted vs true trajectories of one trial (PNG)")
    p.add_argument("run_dir")
    add_data_args(p)
    p.add_argument("--trial", default=None, help="SUBJECT/NAME (default: the first trial)")
    p.add_argument("--start", type=float, default=5.0, help="seconds")
    p.add_argument("--duration", type=float, default=4.0, help="seconds")
    p.add_argument("--every", type=int, default=40, help="steps between plotted predictions")
    p.add_argument("--nfe", type=int, default=None)
    p.add_argument("--png", required=True)
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("ablate", help="ablations: nfe, obs-steps, usage-steps, horizon, alpha, uv-ratio")
    asub = p.add_subparsers(dest="ablation", metavar="ABLATION")
    from exotraj.commands.report import add_ablation_commands

    add_ablation_commands(asub)
    q = asub.add_parser("nfe", help="accuracy and latency of a flow model vs NFE")
    q.add_argument("run_dir")
    add_data_args(q, subjects=True)
    q.add_argument("--nfe", default="1,3,10")
    q.add_argument("--json", default=None)
    eval_opts(q)
    q.set_defaults(func=cmd_ablate_nfe)
    q = asub.add_parser("obs-steps", help="train and evaluate at several observation lengths T_o")
    q.add_argument("--model", default="fastfm", choices=list(PREDICTORS))
    add_data_args(q, train=True, test=True)
    add_budget_args(q)
    q.add_argument("--obs-steps-list", "--lengths", dest="obs_steps_list", default="50,250,500")
    q.add_argument("--out", default=None)
    q.add_argument("--json", default=None)
    eval_opts(q)
    q.set_defaults(func=cmd_ablate_obs)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
