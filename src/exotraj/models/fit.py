"""Train one predictor on a split, as ``exotraj train``, ``compare`` and ``ablate obs-steps`` do:
the recipe (:class:`FitRecipe`), the windows, the normalisation, fine-tuning from a parent,
the saved record of data and split, and the spread calibration of the flow models.

    from exotraj.data.preprocess import load_prepared
    from exotraj.data.splits import make_split
    P, prep = load_prepared("synthetic")
    split = make_split(P, ["S01", "S02"], ["S03"])
    model, summary = fit_predictor("fastfm", P, split, prep, FitRecipe(train=TrainConfig(max_steps=50)))
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from exotraj.errors import ConfigError, ExotrajError
from exotraj.models.train import TrainConfig
from exotraj.timing import Timing


@dataclass(frozen=True)
class FitRecipe:
    """How a predictor is trained, besides its name, data and split.

    ``preset``: the model sizes (``cpu``, ``paper``, ``paper-exact``); ``train``: budget and
    optimiser (its ``seed`` seeds the run); ``obs_steps``: T_o (None: :class:`Timing`'s, or the
    parent's when fine-tuning); ``dataset`` and ``split_seed``: recorded with the model;
    ``init_from``: a parent run to fine-tune (:mod:`exotraj.models.finetune`) with
    ``freeze_encoder`` / ``refit_normalization``, ``refit_toward_parent`` (the anchored head's
    linear part refitted by ridge toward the parent's) and ``l2sp`` (the L2-SP weight); with
    ``finetune_budget`` the budget fields left at their defaults are
    :func:`~exotraj.models.finetune.finetune_budget`'s for the training minutes; ``rehearsal``:
    the share of each batch drawn from the parent's own training data (read from
    ``replay_root``, else the folders the parent recorded; None: the default share, 0: none;
    :func:`~exotraj.models.rehearsal.rehearse`)."""

    preset: str = "cpu"
    train: TrainConfig = field(default_factory=TrainConfig)
    obs_steps: int | None = None
    dataset: str | None = None
    split_seed: int = 0
    progress: bool = True
    init_from: str | Path | None = None
    freeze_encoder: bool = False
    refit_normalization: bool = False
    refit_toward_parent: bool = False
    l2sp: float = 0.0
    finetune_budget: bool = True
    rehearsal: float | None = None
    replay_root: str | None = None

    def __post_init__(self):
        if self.rehearsal is not None:
            if not 0 <= self.rehearsal < 1:
                raise ConfigError(f"--rehearsal: expected a share in [0, 1), got {self.rehearsal!r}")
            if self.rehearsal > 0 and not self.init_from:
                raise ConfigError("--rehearsal rehearses the parent's data: it needs --init-from RUN_DIR")

    def timing(self) -> Timing:
        return Timing() if self.obs_steps is None else Timing(obs_steps=self.obs_steps)


def fit_predictor(name: str, P, split, prep_cfg, recipe: FitRecipe, out_dir: str | Path | None = None,
                  timing: Timing | None = None, overrides: dict | None = None, resume: bool = False,
                  extra: dict | None = None, log=None, on_validation=None):
    """Train predictor ``name`` on ``split`` of the prepared trials ``P`` (prepared with
    ``prep_cfg``); returns ``(model, summary)``. ``out_dir``: the run folder (None: not saved);
    ``overrides``: model config options; ``extra``: more entries for the checkpoint's record;
    ``on_validation``: the training loop's validation hook (:func:`~exotraj.models.train.train_predictor`)."""
    from exotraj.data.splits import split_record, test_subjects_of
    from exotraj.data.windows import WindowSet
    from exotraj.models.registry import build_predictor
    from exotraj.models.train import fit_normalizer, seed_everything, train_predictor

    timing = timing or recipe.timing()
    init = recipe.init_from
    if init:  # fine-tuning: the parent's architecture and timing (models/finetune.py)
        from exotraj.models.finetune import parent_config

        _, _, pconf, ptiming = parent_config(init, name)
        timing = ptiming if recipe.obs_steps is None else timing
        overrides = dict(pconf, **(overrides or {}))
    tcfg = recipe.train
    train_ws = WindowSet(P, split.train, timing, stride=1)
    val_ws = WindowSet(P, split.val, timing, stride=5)
    if len(train_ws) == 0:
        raise ExotrajError(f"no training windows of length T_o + T_p = {timing.obs_steps + timing.pred_steps}")
    seed_everything(tcfg.seed)
    model = build_predictor(name, recipe.preset, timing, prep_cfg.feature_names, fit_normalizer(train_ws),
                            **(overrides or {}))
    if init:
        from exotraj.models.finetune import (add_l2sp, finetune_budget, given_fields, init_from,
                                             refit_head_toward_parent)
        from exotraj.models.rehearsal import rehearse

        parent = init_from(model, init, freeze_encoder=recipe.freeze_encoder,
                           refit_normalization=recipe.refit_normalization)
        extra = dict(extra or {}, parent=parent)
        if recipe.refit_toward_parent and parent["linear_head"] == "parent":
            extra["linear_refit"] = refit_head_toward_parent(model, train_ws, val_ws, log=log)
        add_l2sp(model, recipe.l2sp)
        if recipe.finetune_budget and not resume:
            minutes = sum(s.stop - s.start for s in split.train) / timing.rate_hz / 60
            tcfg = finetune_budget(tcfg, minutes, given_fields(tcfg))
        train_ws, rec = rehearse(train_ws, init, prep_cfg.to_dict(), recipe.rehearsal, tcfg.seed,
                                 recipe.replay_root, log=log)
        if rec is not None:
            extra["rehearsal"] = rec
    ex = {"preprocess": prep_cfg.to_dict(), "dataset": recipe.dataset,
          "train_subjects": list(split.train_subjects), "split_seed": recipe.split_seed,
          "test_subjects": test_subjects_of(P, split), "split_segments": split_record(P, split)}
    ex.update(extra or {})
    summary = train_predictor(model, train_ws, val_ws, tcfg, out_dir, extra=ex, resume=resume,
                              progress=recipe.progress, log=log, start_eval=bool(init),
                              on_validation=on_validation)
    if model.is_flow and len(val_ws):
        from exotraj.models.evaluate import calibrate_spread
        from exotraj.models.registry import update_saved

        cal = calibrate_spread(model, val_ws, k=8, max_windows=1000)
        summary["spread_calibration"] = cal
        if out_dir is not None:
            update_saved(out_dir, model, {"spread_calibration": cal})
    return model, summary
