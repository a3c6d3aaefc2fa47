"""The predictor comparison (``exotraj compare``, paper Table 2): every model trained and
evaluated on the same split -- one cross-subject split, or leave-one-subject-out folds --
with several seeds where asked, side by side in separate processes where asked; the summaries
over seeds and folds and the Markdown tables of the result.

    from exotraj.evaluation.compare import CompareConfig, compare_markdown, run_compare
    from exotraj.models.train import TrainConfig
    res = run_compare(CompareConfig(dataset="synthetic", train_subjects=("S01", "S02"),
                                    test_subjects=("S03",), models=("fastfm", "tcn"),
                                    train=TrainConfig(max_steps=200)))
    print(compare_markdown(res))

:func:`run_compare` returns a :class:`CompareResult`; ``to_dict()`` is the JSON of
``exotraj compare --json``, and every table builder here reads that dict (so a saved JSON can be
re-tabled).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from exotraj.data.channels import DEFAULT_FEATURES
from exotraj.errors import ConfigError, ExotrajError
from exotraj.models.train import TrainConfig

DEFAULT_MODELS = ("fastfm", "fm", "lstm", "tcn", "transformer", "linear")


@dataclass(frozen=True)
class CompareConfig:
    """What is compared, on what, and how each model is trained and scored.

    Data: ``dataset``/``root``/``features``, the split's ``train_subjects`` (empty: every subject
    but the test ones) and ``test_subjects`` (required unless ``loso``), ``split_seed``.
    Models: ``models``; the NFEs of ``fm`` (``fm_nfes``) and of the other flow models
    (``fastfm_nfes``); ``preset``; ``overrides`` (model config options, each given to the models
    that have it); ``obs_steps`` (T_o; None: the default).
    Training: ``train`` (its ``seed`` is the default seed); ``seeds`` (empty: ``train.seed``),
    trained for ``seed_models`` (empty: all models; the others get the first seed only);
    ``jobs`` > 1 trains that many runs side by side, each an ``exotraj train`` process with one
    torch thread (needs ``out``).
    Scoring: ``stride`` and ``max_windows`` of the test windows, ``uncertainty`` sampled
    trajectories per window (flow models), ``latency_n`` timed batch-1 calls.
    ``out``: folder of the trained runs (``out/<split>/<model>[_s<seed>]``; None: not saved).
    """

    dataset: str = "hipexo-kang"
    root: str | None = None
    features: str = DEFAULT_FEATURES
    train_subjects: tuple[str, ...] = ()
    test_subjects: tuple[str, ...] = ()
    split_seed: int = 0
    loso: bool = False
    models: tuple[str, ...] = DEFAULT_MODELS
    fm_nfes: tuple[int, ...] = (1, 3, 10)
    fastfm_nfes: tuple[int, ...] = (1,)
    preset: str = "cpu"
    overrides: dict = field(default_factory=dict)
    obs_steps: int | None = None
    train: TrainConfig = field(default_factory=TrainConfig)
    seeds: tuple[int, ...] = ()
    seed_models: tuple[str, ...] = ()
    jobs: int = 1
    stride: int = 10
    max_windows: int | None = None
    uncertainty: int = 0
    latency_n: int = 200
    out: str | Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        for k in ("train_subjects", "test_subjects", "models", "fm_nfes", "fastfm_nfes", "seeds", "seed_models"):
            object.__setattr__(self, k, tuple(getattr(self, k)))
        object.__setattr__(self, "models", self.models or DEFAULT_MODELS)
        object.__setattr__(self, "jobs", max(1, int(self.jobs or 1)))
        for k in ("fm_nfes", "fastfm_nfes"):
            if any(v < 1 for v in getattr(self, k)):
                raise ConfigError(f"{k}: values must be >= 1, got {getattr(self, k)}")

    @property
    def seed_list(self) -> list[int]:
        return list(self.seeds) or [self.train.seed]

    @property
    def seeded_models(self) -> list[str]:
        return list(self.seed_models) or list(self.models)


@dataclass
class CompareResult:
    """The folds (one per split; each with its ``results`` per run, table ``rows`` per (model,
    NFE) and ``seed_summary``) and the comparison's settings; ``to_dict()`` is the JSON."""

    folds: list[dict]
    models: list[str]
    loso: bool
    dataset: str
    preset: str
    window_stride: int
    wall_minutes: float
    seeds: list[int]
    seed_models: list[str]
    features: str
    train_config: dict
    overrides: dict
    command: str | None = None
    loso_summary: list[dict] | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.loso_summary is None:
            del d["loso_summary"]
        return d


def accepts(name: str, key: str) -> bool:
    """Whether predictor ``name`` has the config option ``key`` (fm's alpha is fixed at 0)."""
    from exotraj.models.registry import CONFIGS

    return key in {f.name for f in fields(CONFIGS[name])} and not (name == "fm" and key == "alpha")


def _recipe(cfg: CompareConfig, seed: int):
    from exotraj.models.fit import FitRecipe

    return FitRecipe(preset=cfg.preset, train=replace(cfg.train, seed=seed), obs_steps=cfg.obs_steps,
                     dataset=cfg.dataset, split_seed=cfg.split_seed, progress=cfg.progress)


def run_compare(cfg: CompareConfig, log: Callable[[str], None] = print) -> CompareResult:
    """Train and evaluate every model of ``cfg`` on each split; see :class:`CompareConfig`."""
    from exotraj.data.preprocess import load_prepared
    from exotraj.data.splits import SplitConfig, loso_splits, make_split, test_subjects_of
    from exotraj.models.evaluate import eval_sets
    from exotraj.models.fit import fit_predictor

    models = list(cfg.models)
    train_subj, test_subj = list(cfg.train_subjects), list(cfg.test_subjects)
    P, prep = load_prepared(cfg.dataset, cfg.root, cfg.features, (train_subj + test_subj) if train_subj else None)
    scfg = SplitConfig(seed=cfg.split_seed)
    if cfg.loso:
        splits = loso_splits(P, scfg)
    else:
        if not test_subj:
            raise ConfigError("compare needs --test-subjects (or --loso)")
        train_subj = train_subj or [s for s in sorted({p.trial.subject for p in P}) if s not in test_subj]
        splits = [make_split(P, train_subj, test_subj, scfg, name="crosssub")]
    overrides = dict(cfg.overrides)
    unused = [k for k in overrides if not any(accepts(n, k) for n in models)]
    if unused:
        raise ConfigError(f"--set: option(s) {unused} apply to none of the models {models}")
    out_root = Path(cfg.out) if cfg.out else None
    seeds, seed_models = cfg.seed_list, cfg.seeded_models
    if cfg.jobs > 1 and out_root is None:
        raise ConfigError("compare --jobs N trains in separate processes and needs --out for their run folders")
    folds = []
    t0 = time.time()
    for split in splits:
        plan = [(name, seed) for name in models for seed in (seeds if name in seed_models else seeds[:1])]
        ov_of = {name: {k: v for k, v in overrides.items() if accepts(name, k)} for name in models}

        def run_dir_of(name, seed):
            if out_root is None:
                return None
            return out_root / split.name / (name if len(seeds) == 1 else f"{name}_s{seed}")

        if cfg.jobs > 1:
            _train_side_by_side(cfg, split, P, plan, ov_of, run_dir_of, log, t0)
        results = []
        for name, seed in plan:
            run_dir = run_dir_of(name, seed)
            if cfg.jobs > 1:
                from exotraj.models.registry import load_predictor

                model = load_predictor(run_dir)
                summ = json.loads((run_dir / "train_log.json").read_text())
            else:
                model, summ = fit_predictor(name, P, split, prep, _recipe(cfg, seed), run_dir, overrides=ov_of[name],
                                            log=log)
            nfes = (list(cfg.fm_nfes) if name == "fm" else list(cfg.fastfm_nfes)) if model.is_flow else [1]
            ev = eval_sets(model, P, split.test, nfes, cfg.stride, cfg.uncertainty if model.is_flow else 0,
                           cfg.max_windows, latency_n=cfg.latency_n)
            summ = {k: v for k, v in summ.items() if k != "history"}
            results.append({"model": name, "seed": seed, "is_flow": model.is_flow, "nfes": nfes, "train": summ, **ev})
            log(f"[{time.time() - t0:6.0f}s] {split.name} {name} seed {seed}: {summ['steps']} steps in "
                f"{summ['train_minutes']:.1f} min; crosssub ADE(40) "
                + ", ".join(f"nfe{n}={ev['by_nfe'][str(n)].get('crosssub', {}).get('ade', {}).get('combined', {}).get('40', float('nan')):.4f}"
                            for n in nfes))
        folds.append({"split": split.name, "train_subjects": split.train_subjects,
                      "test_subjects": test_subjects_of(P, split),
                      "results": results, "rows": table_rows(results), "seed_summary": seed_summary(results)})
    res = CompareResult(folds=folds, models=models, loso=bool(cfg.loso), dataset=cfg.dataset, preset=cfg.preset,
                        window_stride=cfg.stride, wall_minutes=(time.time() - t0) / 60, seeds=seeds,
                        seed_models=seed_models, features=cfg.features, train_config=cfg.train.to_dict(),
                        overrides=overrides)
    if cfg.loso:
        res.loso_summary = loso_summary(res.to_dict())
    return res


#: the TrainConfig fields forwarded to the side-by-side ``exotraj train`` processes, and their flags
_TRAIN_FLAGS = (("max_steps", "--max-steps"), ("max_minutes", "--max-minutes"), ("batch_size", "--batch-size"),
                ("lr", "--lr"), ("weight_decay", "--weight-decay"), ("warmup_steps", "--warmup-steps"),
                ("val_every", "--val-every"), ("patience", "--patience"), ("offset_aug_rad", "--offset-aug"),
                ("amplitude_aug", "--amplitude-aug"), ("time_warp_aug", "--time-warp-aug"), ("ema", "--ema"))
#: fields the processes get otherwise (the seed per run, the threads) or that have no flag
_NOT_FORWARDED = ("seed", "num_threads")


def train_argv(cfg: CompareConfig, split, test: list[str], name: str, seed: int, run_dir, overrides: dict) -> list[str]:
    """The ``exotraj train`` command of one run of a side-by-side compare: the split's subjects,
    the recipe's options that differ from the defaults, one torch thread (or the recipe's)."""
    a = [sys.executable, "-m", "exotraj.cli", "train", "--model", name, "--dataset", cfg.dataset,
         "--features", cfg.features, "--split-seed", str(cfg.split_seed), "--train-subjects",
         ",".join(split.train_subjects), "--preset", cfg.preset, "--seed", str(seed), "--no-progress",
         "--threads", str(cfg.train.num_threads or 1), "--out", str(run_dir)]
    if cfg.root:
        a += ["--root", str(cfg.root)]
    if test:
        a += ["--test-subjects", ",".join(test)]
    default = TrainConfig()
    flags = dict(_TRAIN_FLAGS)
    for f in fields(TrainConfig):
        v = getattr(cfg.train, f.name)
        if f.name in _NOT_FORWARDED or v == getattr(default, f.name):
            continue
        if f.name == "tensorboard":  # a switch: only its off form is a flag
            a.append("--no-tensorboard")
            continue
        if f.name not in flags or v is None:
            raise ConfigError(f"compare --jobs: train.{f.name}={v!r} cannot be passed to `exotraj train` (no "
                              f"such option); use jobs=1")
        a += [flags[f.name], str(v)]
    if cfg.obs_steps is not None:
        a += ["--obs-steps", str(cfg.obs_steps)]
    for k, v in overrides.items():
        a += ["--set", f"{k}={v}"]
    return a


def _train_side_by_side(cfg: CompareConfig, split, P, plan, ov_of, run_dir_of, log, t0) -> None:
    """Train the plan's runs as separate ``exotraj train`` processes, ``cfg.jobs`` at a time, each
    with one torch thread (on a small machine two single-thread runs beat one two-thread run)."""
    import subprocess
    from concurrent.futures import ThreadPoolExecutor

    from exotraj.data.splits import test_subjects_of

    test = test_subjects_of(P, split)

    def one(item):
        name, seed = item
        rd = run_dir_of(name, seed)
        rd.mkdir(parents=True, exist_ok=True)
        with open(rd / "train.log", "w") as f:
            argv = train_argv(cfg, split, test, name, seed, rd, ov_of[name])
            rc = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            tail = (rd / "train.log").read_text()[-600:]
            raise ExotrajError(f"training {name} (seed {seed}) failed with exit code {rc}; {rd / 'train.log'}:\n{tail}")
        log(f"[{time.time() - t0:6.0f}s] {split.name} {name} seed {seed}: trained -> {rd}")

    with ThreadPoolExecutor(max_workers=cfg.jobs) as ex:
        list(ex.map(one, plan))


# -- summaries ------------------------------------------------------------------------------------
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


def _mean_std(values: list[float], keep: bool = False) -> dict:
    v = np.array(values)
    out = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
    if keep:
        out["values"] = v.round(5).tolist()
    return out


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
            row[k] = _mean_std([x[k] for x in lst], keep=True)
        out.append(row)
    return out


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
                    row[f"{metric}.{grp}.{h}"] = _mean_std([x[metric][grp][h] for x in lst])
        out.append(row)
    return out


# -- Markdown -------------------------------------------------------------------------------------
def _f(x, nd=4):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def markdown_table(rows: list[dict]) -> str:
    """Every (model, NFE) row: InDist and CrossSub combined ADE and R²ₚ at 20 and 40, latency, minutes."""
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
    """Per (model, NFE): angle and velocity ADE at 20 and 40, r2 and R²ₚ at 40, on set ``s``."""
    lines = ["| Method | NFE | angle ADE 20 | angle ADE 40 | velocity ADE 20 | velocity ADE 40 | "
             "r2 angle 40 | r2 velocity 40 | R²ₚ angle 40 | R²ₚ velocity 40 |", "|" + "---|" * 10]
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


def markdown_seed_table(summary: list[dict], set_name: str = "crosssub") -> str:
    """The seed summary of one test set, sorted by combined ADE 40 (mean ± std where seeds > 1)."""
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


def markdown_loso_summary(summary: list[dict]) -> str:
    """Mean ± std over LOSO folds of CrossSub combined ADE 20 / 40 and R²ₚ 40 per (model, NFE)."""
    lines = ["| Method | NFE | folds | CrossSub ADE 20 (mean ± std) | CrossSub ADE 40 (mean ± std) | R²ₚ 40 % |",
             "|---|---|---|---|---|---|"]
    for r in summary:
        a20, a40, rp = r["ade.combined.20"], r.get("ade.combined.40", r["ade.combined.20"]), r.get(
            "r2_paper.combined.40", r["r2_paper.combined.20"])
        lines.append(f"| {r['model']} | {r['nfe'] or '—'} | {r['folds']} | {a20['mean']:.4f} ± {a20['std']:.4f} | "
                     f"{a40['mean']:.4f} ± {a40['std']:.4f} | {100 * rp['mean']:.2f} ± {100 * rp['std']:.2f} |")
    return "\n".join(lines)


def compare_markdown(res: CompareResult | dict) -> str:
    """The text ``exotraj compare`` prints (and writes with ``--markdown``)."""
    if isinstance(res, CompareResult):
        res = res.to_dict()
    parts = []
    if res["loso"]:
        summary = res.get("loso_summary") or loso_summary(res)
        parts.append(markdown_loso_summary(summary))
        parts.append("CrossSub combined ADE 40 per fold:\n\n" + markdown_loso_folds(res))
    else:
        fold = res["folds"][0]
        parts.append("CrossSub, mean ± std over seeds (sorted by combined ADE 40):\n\n"
                     + markdown_seed_table(fold["seed_summary"], "crosssub"))
        parts.append("InDist, mean ± std over seeds:\n\n" + markdown_seed_table(fold["seed_summary"], "indist"))
        parts.append("Every run:\n\n" + markdown_table(fold["rows"]))
        parts.append("CrossSub by channel group:\n\n" + markdown_groups(fold["rows"]))
        parts.append("Budget and training of every run:\n\n" + markdown_budget(fold["results"]))
        unc = markdown_uncertainty(fold["results"])
        if unc:
            parts.append("Uncertainty (flow models, sampled trajectories):\n\n" + unc)
    return "\n\n".join(parts)
