"""Options of the predictor commands (``train``, ``evaluate``, ``compare``, ``ablate``,
``transfer``): the data and training-budget flags and their translation into
:class:`~exotraj.models.train.TrainConfig` / :class:`~exotraj.models.fit.FitRecipe`."""

from __future__ import annotations

import argparse

from exotraj.errors import ConfigError
from exotraj.data.channels import DEFAULT_FEATURES


def csv_list(s: str | None) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()] if s else []


def ints(s: str | None, what: str) -> list[int]:
    try:
        out = [int(x) for x in csv_list(s)]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated integers, got {s!r}") from None
    if any(v < 1 for v in out):
        raise ConfigError(f"{what}: values must be >= 1, got {s!r}")
    return out


def seed_list(spec: str | None, default: int) -> list[int]:
    if not spec:
        return [default]
    try:
        return [int(x) for x in csv_list(spec)]
    except ValueError:
        raise ConfigError(f"--seeds: expected comma-separated integers, got {spec!r}") from None


def _value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return v


def overrides(items: list[str] | None) -> dict:
    """``--set KEY=VALUE`` items as a dict (numbers and true/false converted)."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip().replace("-", "_")] = _value(v.strip())
    return out


def add_data_args(p: argparse.ArgumentParser, train: bool = False, test: bool = False, subjects: bool = False):
    several = " (train: a comma list trains on several datasets at once)" if train else ""
    p.add_argument("--dataset", default="hipexo-kang", help=f"dataset reader name (default hipexo-kang){several}")
    p.add_argument("--root", default=None, help="dataset folder" + (" (several datasets: one per dataset, "
                                                                     "comma-separated)" if train else ""))
    p.add_argument("--features", default=DEFAULT_FEATURES, help=f"feature preset (default {DEFAULT_FEATURES})")
    if train:
        p.add_argument("--train-subjects", default=None, help="comma-separated training subjects")
    if test:
        p.add_argument("--test-subjects", default=None, help="comma-separated cross-subject test subjects")
    if subjects:
        p.add_argument("--subjects", default=None, help="comma-separated subjects to evaluate on")
    p.add_argument("--split-seed", type=int, default=0, help="seed of the InDist/validation blocks")


def add_eval_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--stride", type=int, default=10, help="test window stride (default 10)")
    q.add_argument("--max-windows", type=int, default=None, help="cap on test windows per set (evenly spaced)")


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
    g.add_argument("--no-tensorboard", action="store_true",
                   help="no TensorBoard curves (default: event files in <out>/tb)")


#: budget flags (argparse attribute) -> TrainConfig field
_TRAIN_FIELDS = (("max_steps", "max_steps"), ("max_minutes", "max_minutes"), ("batch_size", "batch_size"),
                 ("lr", "lr"), ("weight_decay", "weight_decay"), ("warmup_steps", "warmup_steps"),
                 ("val_every", "val_every"), ("patience", "patience"), ("offset_aug", "offset_aug_rad"),
                 ("amplitude_aug", "amplitude_aug"), ("time_warp_aug", "time_warp_aug"), ("ema", "ema"),
                 ("threads", "num_threads"))


def train_config(args, **base):
    """The :class:`TrainConfig` of :func:`add_budget_args`' flags (unset flags: the defaults)."""
    from exotraj.models.train import TrainConfig

    d = dict(base)
    for a, k in _TRAIN_FIELDS:
        v = getattr(args, a, None)
        if v is not None:
            d[k] = v
    d["seed"] = args.seed
    if getattr(args, "no_tensorboard", False):
        d["tensorboard"] = False
    return TrainConfig(**d)


def fit_recipe(args):
    """The :class:`~exotraj.models.fit.FitRecipe` of the budget, data and fine-tuning flags."""
    from exotraj.models.fit import FitRecipe

    return FitRecipe(preset=args.preset, train=train_config(args), obs_steps=getattr(args, "obs_steps", None),
                     dataset=getattr(args, "dataset", None), split_seed=getattr(args, "split_seed", 0),
                     progress=not getattr(args, "no_progress", False), init_from=getattr(args, "init_from", None),
                     freeze_encoder=getattr(args, "freeze_encoder", False),
                     refit_normalization=getattr(args, "refit_normalization", False),
                     refit_toward_parent=getattr(args, "refit_head_toward_parent", False),
                     l2sp=getattr(args, "l2sp", 0.0) or 0.0,
                     rehearsal=getattr(args, "rehearsal", None), replay_root=getattr(args, "replay_root", None))


def add_rehearsal_args(p, prefix: str = "") -> None:
    """``--rehearsal`` and ``--replay-root`` (fine-tuning on the parent's data as well)."""
    from exotraj.models.rehearsal import FT_REHEARSAL

    p.add_argument("--rehearsal", type=float, default=None, metavar="SHARE",
                   help=prefix + "share of each batch drawn from the parent's own training data (experience "
                        f"replay; default {FT_REHEARSAL:g}, skipped with a note where that data is not found; "
                        "0: off)")
    p.add_argument("--replay-root", default=None, metavar="DIR[,DIR]",
                   help=prefix + "folders of the parent's training datasets for --rehearsal, in its order "
                        "(default: the folders its checkpoint recorded)")
