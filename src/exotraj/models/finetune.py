"""Fine-tuning: start a predictor from a trained run's weights (``exotraj train --init-from``).

The new model must have the parent's architecture: the same predictor, the same timing and the
same config, apart from settings that only shape training (:data:`TRAINING_ONLY`). What is
taken from the parent:

- **Same feature list**: every weight and buffer. The normalisation stays the parent's unless
  ``refit_normalization`` (then the feature and target statistics are the new data's).
- **Another feature list** (``on_feature_change="transfer"``): the trunk only. The input layers
  (every tensor whose shape depends on the number of input channels, found by building the same
  architecture with one channel more) keep their fresh initialisation, the feature statistics are
  the new data's, and the anchored head's linear part is refitted. ``"refuse"`` raises instead.

The anchored head's closed-form linear part (``W z + b`` and the per-step scale ``s``, see
:mod:`exotraj.models.head`) is kept from the parent by default: the network's output is the
remainder of *that* linear prediction, so refitting it would move the starting point away from
the parent's predictions (the first evaluation would no longer be the parent's). It is refitted
on the new data -- by :func:`exotraj.models.train.train_predictor`, which fits it whenever its
ridge strength ``lam`` is 0 -- when the feature list differs, when the normalisation is refitted
(its inputs are normalised features) or when ``refit_head`` is asked for.

``freeze_encoder`` stops the gradient of the observation encoder (patch embedding and encoder
layers; the LSTM / TCN trunk of the regressors); re-initialised input layers stay trainable.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exotraj.data.normalize import Normalizer
from exotraj.errors import ExotrajError
from exotraj.models.base import Predictor
from exotraj.models.legacy import saved_config, saved_nfe, saved_state
from exotraj.models.registry import CONFIGS, build_predictor, read_payload
from exotraj.timing import Timing

#: config keys that change how a model is trained or sampled, not its weights' meaning
TRAINING_ONLY = frozenset({"nfe", "dropout", "consistency", "temperature", "lambdas", "fit_windows", "t_loc",
                           "t_scale", "alpha"})
#: state-dict prefixes of the observation encoder, per network family
ENCODER_PREFIXES = ("net.embed.", "net.enc.", "net.enc_norm.", "embed.", "lstm.", "blocks.")
_NORM_KEYS = ("feat_mean", "feat_std", "targ_mean", "targ_std")
_FEATURE_CHANGES = ("transfer", "refuse")


def parent_config(parent_run_dir: str | Path, name: str | None = None) -> tuple[str, str | None, dict, Timing]:
    """The parent's predictor name, preset, config dict and timing: what a fine-tuned model is built
    with; refuses a parent that is not a ``name`` model (when given)."""
    p = read_payload(parent_run_dir)
    if name is not None and p["name"] != name:
        raise ExotrajError(f"--init-from {parent_run_dir}: the parent is a {p['name']!r} model, this run trains "
                           f"{name!r}; fine-tuning needs the same architecture (pass --model {p['name']})")
    return p["name"], p.get("preset"), _parent_conf(p, str(parent_run_dir)), Timing.from_dict(p["timing"])


def _parent_conf(payload: dict, where: str) -> dict:
    """The parent's full config as the loader reads it (:mod:`.legacy`: a parent saved before
    ``loss_weight`` trains its child with ``"step"``, one saved before the anchored head is the
    absolute-head model it was)."""
    return CONFIGS[payload["name"]].from_dict(saved_config(payload, where)).to_dict()


def input_keys(model: Predictor) -> set[str]:
    """State-dict keys whose shape depends on the number of input channels: the input layers,
    the feature statistics and the anchored head's linear part."""
    probe = build_predictor(model.name, model.preset or "cpu", model.timing,
                            tuple(model.feature_names) + ("probe_extra_channel",), None,
                            **model.config.to_dict())
    mine, other = model.state_dict(), probe.state_dict()
    return {k for k, v in mine.items() if k not in other or tuple(other[k].shape) != tuple(v.shape)}


def _check_architecture(model: Predictor, payload: dict, where: str) -> None:
    if payload["name"] != model.name:
        raise ExotrajError(f"{where}: the parent is a {payload['name']!r} model, this run trains {model.name!r}; "
                           f"fine-tuning needs the same architecture (pass --model {payload['name']})")
    if Timing.from_dict(payload["timing"]) != model.timing:
        raise ExotrajError(f"{where}: the parent's timing {payload['timing']} differs from this run's "
                           f"{model.timing.to_dict()}; fine-tuning needs the same T_o and T_p")
    mine, theirs = model.config.to_dict(), _parent_conf(payload, where)
    diff = sorted(k for k in set(mine) | set(theirs)
                  if k not in TRAINING_ONLY and _norm(mine.get(k)) != _norm(theirs.get(k)))
    if diff:
        shown = ", ".join(f"{k}: parent {theirs.get(k)!r}, here {mine.get(k)!r}" for k in diff)
        raise ExotrajError(f"{where}: the architecture differs from the parent's ({shown}); fine-tuning needs "
                           f"the same architecture (drop the --set/--preset that changes it)")


def _norm(v):
    return list(v) if isinstance(v, tuple) else v


def _normalizer_from(model: Predictor) -> Normalizer:
    return Normalizer(*(getattr(model, k).detach().cpu().numpy().astype(np.float64) for k in _NORM_KEYS))


def init_from(model: Predictor, parent_run_dir: str | Path, *, freeze_encoder: bool = False,
              refit_normalization: bool = False, refit_head: bool = False,
              on_feature_change: str = "transfer") -> dict:
    """Load the parent's weights into ``model`` (in place) and return the parent record for the
    checkpoint's ``extra["parent"]``.

    ``model`` is built for the new data: its feature list and its normaliser (fitted on the new
    training windows) are the ones used when they cannot or should not be the parent's.
    """
    if on_feature_change not in _FEATURE_CHANGES:
        raise ExotrajError(f"on_feature_change must be one of {_FEATURE_CHANGES}, got {on_feature_change!r}")
    where = f"--init-from {parent_run_dir}"
    payload = read_payload(parent_run_dir)
    _check_architecture(model, payload, where)
    parent_feats = tuple(payload["feature_names"])
    same_features = parent_feats == tuple(model.feature_names)
    if not same_features and on_feature_change == "refuse":
        missing = [c for c in parent_feats if c not in model.feature_names]
        added = [c for c in model.feature_names if c not in parent_feats]
        raise ExotrajError(f"{where}: the parent was trained on other input channels (parent lacks "
                           f"{added or 'none'}, this run lacks {missing or 'none'}; parent features "
                           f"{list(parent_feats)}); refusing to transfer only the trunk")
    state = saved_state(payload)
    mine = model.state_dict()
    fresh = {k: v.clone() for k, v in mine.items()}
    skip = set() if same_features else input_keys(model)
    head_keys = {k for k in mine if k.startswith("anchor_head.")}
    refit_lin = model.anchor_head is not None and (refit_head or refit_normalization or not same_features)
    load = {}
    for k, v in mine.items():
        if k in skip:
            continue
        if k not in state or tuple(state[k].shape) != tuple(v.shape):
            raise ExotrajError(f"{where}: the parent's weights do not fit this model ({k}: parent "
                               f"{None if k not in state else list(state[k].shape)}, here {list(v.shape)})")
        load[k] = state[k]
    merged = dict(fresh, **load)
    if refit_normalization or not same_features:
        # the new data's feature statistics; the target ones too when asked for
        for k in ("feat_mean", "feat_std") + (("targ_mean", "targ_std") if refit_normalization else ()):
            merged[k] = fresh[k]
    if refit_lin:
        for k in head_keys:
            merged[k] = fresh[k]  # zeros, lam = 0: train_predictor refits it in closed form
    model.load_state_dict(merged)
    model.normalizer = _normalizer_from(model)
    frozen = []
    if freeze_encoder:
        for name, prm in model.named_parameters():
            if name.startswith(ENCODER_PREFIXES) and name not in skip:
                prm.requires_grad_(False)
                frozen.append(name)
        if not frozen:
            raise ExotrajError(f"{where}: --freeze-encoder: {model.name} has no encoder parameters to freeze")
    extra = payload.get("extra") or {}
    return {"run_dir": str(Path(parent_run_dir).resolve()), "git_commit": payload.get("git_commit"),
            "model": payload["name"], "dataset": extra.get("dataset"),
            "train_subjects": list(extra.get("train_subjects") or []),
            "feature_names": list(parent_feats), "same_features": same_features,
            "reinitialised": sorted(k for k in skip if k in dict(model.named_parameters())),
            "normalization": "refit" if refit_normalization else ("parent targets, new features"
                                                                   if not same_features else "parent"),
            "linear_head": "refit" if refit_lin else "parent", "frozen": frozen,
            "best_val_parent": payload.get("extra", {}).get("best_val")}


def build_finetune(parent_run_dir: str | Path, feature_names, normalizer: Normalizer | None, **options):
    """A model with the parent's architecture for ``feature_names``, initialised from the parent;
    returns ``(model, parent record)``."""
    name, preset, conf, timing = parent_config(parent_run_dir)
    model = build_predictor(name, preset or "cpu", timing, tuple(feature_names), normalizer, **conf)
    model.nfe = saved_nfe(read_payload(parent_run_dir))
    return model, init_from(model, parent_run_dir, **options)


# -- fine-tuning with little data ------------------------------------------------------------------
#: the ridge strengths (relative to the number of windows) tried by :func:`refit_head_toward_parent`;
#: ``inf`` is the parent's linear part itself
TOWARD_LAMBDAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, float("inf"))


def refit_head_toward_parent(model: Predictor, train_ws, val_ws, lambdas=TOWARD_LAMBDAS, max_windows: int = 50_000,
                             log=None) -> dict:
    """Refit the anchored head's linear part ``W z + b`` on the adaptation windows, regularised
    toward the parent's ``W0`` (ridge toward a prior, closed form):

        min_W ||D - Z W||^2 + lambda n ||W - W0||^2   =>   W = (Z'Z + lambda n I)^-1 (Z'D + lambda n W0)

    on centred data (the intercept is not shrunk: ``b = mean(D) - mean(Z) W``), ``n`` the number
    of windows. ``lambda`` is chosen by the whole model's validation loss on ``val_ws`` (the
    network's output added), with ``inf`` -- the parent's part unchanged -- among the candidates,
    so the refit never does worse than the parent on validation. The per-step scale ``s`` stays
    the parent's, so the network's output keeps its meaning. Returns a summary."""
    import torch

    from exotraj.models.head import _fit_rows, centred_moments
    from exotraj.models.train import val_rows, validation_loss

    head = model.anchor_head
    if head is None:
        raise ExotrajError(f"{model.name}: no anchored head (head=absolute): nothing to refit toward the parent")
    if val_ws is None or not len(val_ws):
        raise ExotrajError("refitting the linear part toward the parent needs validation windows (to choose "
                           "its strength); the validation block is empty")
    rows = _fit_rows(len(train_ws), max_windows)
    D_in = head.n_inputs
    czz, czd, zm, dm, n = centred_moments(head, model, train_ws, rows)
    W0, b0 = head.W.detach().double().cpu().numpy(), head.b.detach().double().cpu().numpy()
    vrows = val_rows(val_ws, 2048)
    dev = torch.device("cpu")
    scores, best, best_wb = {}, None, (W0, b0)
    eye = np.eye(D_in)
    for lam in lambdas:
        if np.isinf(lam):
            W, b = W0, b0
        else:
            W = np.linalg.solve(czz + lam * eye, czd + lam * W0)
            b = dm - zm @ W
        head.W.copy_(torch.from_numpy(W).float())
        head.b.copy_(torch.from_numpy(b).float())
        scores[lam] = validation_loss(model, val_ws, vrows, dev)
        if best is None or scores[lam] < scores[best]:
            best, best_wb = lam, (W, b)
    head.W.copy_(torch.from_numpy(best_wb[0]).float())
    head.b.copy_(torch.from_numpy(best_wb[1]).float())
    out = {"lambda": best, "val_scores": {str(k): v for k, v in scores.items()}, "fit_windows": int(n),
           "toward": "parent"}
    if log:
        log(f"linear part refitted toward the parent: lambda {best:g} (validation {scores[best]:.4f}, parent's "
            f"{scores.get(float('inf'), float('nan')):.4f}), {n} windows")
    return out


def add_l2sp(model: Predictor, weight: float) -> None:
    """L2-SP (Li et al. 2018, "Explicit inductive bias for transfer learning"): the training loss
    gets ``weight * sum ||theta - theta0||^2`` over the trainable parameters, ``theta0`` the
    starting (parent's) weights, so a short fine-tuning on little data stays near the parent
    instead of near zero (the optimiser's weight decay). Wraps this instance's ``loss``."""
    import torch

    if not weight > 0:
        return
    start = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}
    inner = model.loss

    def loss(obs_norm, y_norm, generator=None):
        total, logs = inner(obs_norm, y_norm, generator)
        pen = sum((p - start[n].to(p.device)).pow(2).sum() for n, p in model.named_parameters() if n in start)
        pen = weight * pen if isinstance(pen, torch.Tensor) else torch.zeros((), device=total.device)
        return total + pen, dict(logs or {}, l2sp=float(pen.detach()))

    model.loss = loss


#: the fine-tuning budget when none is given (:func:`finetune_budget`), chosen on tmech-hipexo with
#: the adaptation people only (hips-only fast FM from hipexo-kang; adapt on a person's first
#: minute, score on their last 40 %, combined ADE@40; zero-shot Quinn 1.0063, Zhimin 1.7072):
#: lr 3e-4 / 100 steps 0.9252 / 1.7955, 1e-4 0.9560 / 1.7476, 1e-3 0.9341 / 1.8788; lr 3e-4 with
#: 250 steps 0.9145 / 1.8067, 400 steps 0.9100 (Quinn). More steps help the person whose later
#: data is like the first minute (Quinn); nothing beats zero-shot where it is another session
#: (Zhimin). Past about 550 steps the time cap ends the run on this 2-core machine.
FT_STEPS_PER_MINUTE = 400
FT_MIN_STEPS, FT_MAX_STEPS = 60, 600
FT_MAX_MINUTES = 2.5
FT_LR = 3e-4


def finetune_budget(cfg, minutes: float, given=frozenset(), lr: float | None = FT_LR):
    """A :class:`~exotraj.models.train.TrainConfig` for fine-tuning on ``minutes`` of data: steps
    proportional to the data (``FT_STEPS_PER_MINUTE`` per minute, within ``FT_MIN_STEPS`` ..
    ``FT_MAX_STEPS``), at most ``FT_MAX_MINUTES`` minutes, a warm-up of a tenth of the steps, a
    validation every eighth of them, no early stop, learning rate ``lr`` (None: ``cfg``'s). Fields
    named in ``given`` (set by the user) keep ``cfg``'s value."""
    from dataclasses import replace

    steps = int(np.clip(round(FT_STEPS_PER_MINUTE * float(minutes)), FT_MIN_STEPS, FT_MAX_STEPS))
    steps = cfg.max_steps if "max_steps" in given else steps
    d = {"max_steps": steps, "max_minutes": FT_MAX_MINUTES, "warmup_steps": max(1, steps // 10),
         "val_every": max(5, steps // 8), "patience": 10_000}
    if lr is not None:
        d["lr"] = lr
    return replace(cfg, **{k: v for k, v in d.items() if k not in given})


def given_fields(cfg) -> set[str]:
    """The fields of a :class:`~exotraj.models.train.TrainConfig` that differ from the defaults
    (taken as set by the user where the command line does not say)."""
    from dataclasses import fields

    from exotraj.models.train import TrainConfig

    ref = TrainConfig()
    return {f.name for f in fields(cfg) if getattr(cfg, f.name) != getattr(ref, f.name)}
