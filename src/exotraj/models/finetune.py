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

import sys
from pathlib import Path

import numpy as np

from exotraj.data.normalize import Normalizer
from exotraj.errors import ConfigError, ExotrajError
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
#: share of each fine-tuning batch rehearsed from the parent's training data when none is given,
#: chosen the same way (k = 1 minute, seed 0, ADE@40 against zero-shot Quinn 0.9625 / Zhimin
#: 1.7072, by time on the re-import with recorded starts): share 0 gives 0.862 (3 seeds) / 1.807
#: (-10.4 % / +5.9 %), 0.25 0.907 / 1.736 (-5.8 % / +1.7 %), 0.5 0.941 / 1.693 (-2.3 % / -0.8 %),
#: 0.75 0.956 / 1.708 (-0.7 % / +0.0 %); 0.5 at lr 1e-3 0.967 on Quinn. 0.5 is the one share
#: better than zero-shot for both people: less gain where the later data is like the first
#: minute, no loss where it is not.
FT_REHEARSAL = 0.5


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


def replay_segments(prepared: list, pool: list, n: int, window: int, rng: np.random.Generator,
                    offset: int = 0) -> list:
    """``n`` windows of ``window`` samples drawn at random (uniform over samples) from the
    segments ``pool`` of ``prepared``, as one-window segments whose trial index is shifted by
    ``offset`` (the replay trials follow the adaptation trials in one list).

    Rehearsal (experience replay): mixing windows of the parent's own training data into every
    fine-tuning batch keeps the population the parent learned in the loss, so one minute of one
    person at one speed does not pull the model away from the other speeds and people."""
    from exotraj.data.windows import Segment

    usable = [(s, s.stop - s.start - window + 1) for s in pool if s.stop - s.start >= window]
    if n <= 0 or not usable:
        return []
    counts = np.array([c for _, c in usable], dtype=np.float64)
    which = rng.choice(len(usable), size=n, p=counts / counts.sum())
    out = []
    for k in which:
        s, c = usable[k]
        a = s.start + int(rng.integers(0, c))
        out.append(Segment(s.trial + offset, a, a + window))
    return out


def parent_training_data(source_dir: str | Path, preprocess: dict, roots: str | None = None) -> tuple[list, list[dict]]:
    """The source's training subjects (its checkpoint's ``train_subjects``) of the datasets it was
    trained on, prepared with ``preprocess`` (the adapted models' recipe), for rehearsal; returns
    ``(prepared trials, [{dataset, root, subjects}])``. ``roots``: comma-separated dataset folders
    in the order of the source's datasets (None: the folders its checkpoint recorded)."""
    from exotraj.data.multi import load_multi
    from exotraj.data.preprocess import PreprocessConfig

    extra = read_payload(source_dir).get("extra") or {}
    names, subjects = extra.get("dataset"), list(extra.get("train_subjects") or [])
    if not names or not subjects:
        raise ConfigError(f"{source_dir}: the checkpoint does not say which dataset and subjects it was trained "
                          "on, so there is nothing to rehearse (set --rehearsal 0)")
    recorded = {d.get("dataset"): d.get("root") for d in extra.get("datasets") or []}
    given = [r.strip() for r in roots.split(",")] if roots else []
    order = names.split(",")
    if given and len(given) != len(order):
        raise ConfigError(f"--replay-root: the source was trained on {len(order)} dataset(s) ({names}); "
                          f"give one folder each, got {len(given)} ({roots})")
    folders = given or [recorded.get(n) for n in order]
    from exotraj.data.readers import NEEDS_ROOT

    missing = [n for n, r in zip(order, folders) if n in NEEDS_ROOT and (r is None or not Path(r).exists())]
    if missing:
        raise ConfigError(f"--rehearsal needs the source's training data: the folder of {missing} is "
                          f"{'not recorded in ' + str(source_dir) if not given else 'missing'}; pass "
                          f"--replay-root DIR[,DIR] ({names}), or --rehearsal 0")
    prep = PreprocessConfig.from_dict(preprocess)
    md = load_multi(list(zip(order, folders)), prep.features, None, preprocess)
    keep = set(subjects)
    P = [p for p in md.prepared if p.trial.subject in keep]
    if not P:
        raise ConfigError(f"{source_dir}: none of its training subjects {subjects} found in {folders}")
    rec = [{"dataset": n, "root": None if r is None else str(r)} for n, r in zip(order, folders)]
    rec.append({"subjects": sorted({p.trial.subject for p in P}), "trials": len(P),
                "minutes": sum(len(p) / p.trial.sample_rate_hz for p in P) / 60.0})
    return P, rec


def rehearsal_count(n_adapt_windows: int, share: float) -> int:
    """Replay windows for a sampled share ``share`` of each batch (batches are drawn uniformly
    over the training windows): ``share / (1 - share)`` times the adaptation windows."""
    if not 0.0 <= share < 1.0:
        raise ExotrajError(f"rehearsal share must be in [0, 1), got {share}")
    return int(round(n_adapt_windows * share / (1.0 - share)))


def rehearsal_windows(train_ws, replay: list, share: float, seed: int):
    """``train_ws`` with windows of the parent's own training trials ``replay`` mixed in, so that
    a uniformly drawn batch holds a share ``share`` of them (:func:`replay_segments`); returns
    ``(window set, record)``. The replay trials follow the training set's trials in one list."""
    from exotraj.data.windows import Segment, WindowSet

    timing = train_ws.timing
    pool = [Segment(i, 0, len(p)) for i, p in enumerate(replay)]
    rep = replay_segments(replay, pool, rehearsal_count(len(train_ws), share), timing.obs_steps + timing.pred_steps,
                          np.random.default_rng([int(seed), 1]), offset=len(train_ws.prepared))
    ws = WindowSet(list(train_ws.prepared) + list(replay), list(train_ws.segments) + rep, timing,
                   stride=train_ws.stride)
    return ws, {"share": float(share), "replay_windows": len(rep), "adapt_windows": len(train_ws)}


def rehearsal_data(parent_run_dir, preprocess: dict, share: float | None, roots: str | None = None,
                   log=None) -> tuple[float, list, list[dict]]:
    """``(share, the parent's training trials, their record)`` for fine-tuning with rehearsal
    (:func:`parent_training_data`). ``share`` None is the default share (:data:`FT_REHEARSAL`):
    where the parent's data cannot be found it is off (share 0), saying so; a share that was
    asked for and cannot be had is an error."""
    wanted = share is not None
    share = FT_REHEARSAL if share is None else float(share)
    if share <= 0:
        return 0.0, [], []
    try:
        replay, rec = parent_training_data(parent_run_dir, preprocess, roots)
    except ConfigError as e:
        if wanted:
            raise
        (log or (lambda s: print(s, file=sys.stderr)))(f"rehearsal off: {e}")
        return 0.0, [], []
    return share, replay, rec


def rehearse(train_ws, parent_run_dir, preprocess: dict, share: float | None, seed: int, roots: str | None = None,
             log=None):
    """:func:`rehearsal_windows` on the parent's training data (:func:`rehearsal_data`); returns
    ``(window set, record or None)``."""
    share, replay, rec = rehearsal_data(parent_run_dir, preprocess, share, roots, log)
    if share <= 0:
        return train_ws, None
    ws, info = rehearsal_windows(train_ws, replay, share, seed)
    return ws, dict(info, data=rec)
