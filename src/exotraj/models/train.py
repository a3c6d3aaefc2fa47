"""Training runner: random-window batches, AdamW, warm-up + cosine schedule, early stopping on a
validation block, progress bar, resumable checkpoints, TensorBoard curves; single process or DDP
(``torchrun``).

TensorBoard (``<out>/tb/``, :class:`torch.utils.tensorboard.SummaryWriter`): every ``log_every``
steps ``train/loss`` (mean over the interval), ``train/lr``, ``train/grad_norm`` (mean total norm
before clipping) and ``train/clipped_fraction`` (share of the interval's steps whose norm
exceeded ``grad_clip``); at every validation check ``val/loss``.

Distributed: when ``WORLD_SIZE > 1`` is set (``torchrun``) or a process group is already
initialised, the loss module is wrapped in DistributedDataParallel and each rank draws its
batches from its own shard of the training windows (``rows[rank::world]``); only rank 0 writes.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from exotraj.data.channels import HIP_ANGLE
from exotraj.data.normalize import Normalizer
from exotraj.data.windows import WindowSet
from exotraj.errors import ExotrajError
from exotraj.models.base import Predictor
from exotraj.models.registry import save_predictor
from exotraj.validation import in_range, nonnegative, positive, positive_int, validate_fields


@dataclass(frozen=True)
class TrainConfig:
    """The training budget and optimiser. A run stops at ``max_steps``, after ``max_minutes``
    (if set) or when the validation loss has not improved for ``patience`` checks.

    The defaults are the recommended recipe on 2 CPU cores (one torch thread per run): 3000
    steps of 128 windows, AdamW 1e-3 with 200 warm-up steps and a cosine to 5 %, weight EMA
    0.999 (validation and the saved model use the averaged weights), gradient clipping at
    norm 1, a 20-minute cap; amplitude augmentation 0.2 and time warp 0.25 (inputs and labels
    alike; chosen on a validation subject, fast FM combined ADE@40 0.9130 against 0.9656 without
    augmentation); angle-offset augmentation is off. ``tensorboard``: write the training
    curves as TensorBoard event files in ``<out>/tb/``."""

    max_steps: int = positive_int(3000)
    max_minutes: float | None = positive(20.0, allow_none=True)
    batch_size: int = positive_int(128)
    lr: float = positive(1e-3)
    weight_decay: float = nonnegative(1e-4)
    warmup_steps: int = nonnegative(200)
    min_lr_ratio: float = in_range(0.05, 0, 1, closed="[]")
    grad_clip: float = 1.0
    val_every: int = positive_int(250)
    val_windows: int = positive_int(2048)
    patience: int = positive_int(8)
    seed: int = 0
    offset_aug_rad: float = nonnegative(0.0)
    amplitude_aug: float = in_range(0.2, 0, 1)
    time_warp_aug: float = in_range(0.25, 0, 1)
    ema: float = in_range(0.999, 0, 1, label="ema (weight EMA decay)")
    num_threads: int | None = None
    log_every: int = positive_int(10)
    tensorboard: bool = True

    def __post_init__(self):
        validate_fields(self, "train")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def seed_everything(seed: int) -> None:
    import random

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def pick_device() -> torch.device:
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device("cpu")


def fit_normalizer(ws: WindowSet) -> Normalizer:
    """Channel statistics over the samples of the training segments only."""
    feats, targs = [], []
    for seg in ws.segments:
        p = ws.prepared[seg.trial]
        feats.append(p.features[seg.start:seg.stop])
        targs.append(p.targets[seg.start:seg.stop])
    if not feats:
        raise ExotrajError("no training samples to fit the normalisation on")
    return Normalizer.fit(feats, targs)


def lr_factor(step: int, cfg: TrainConfig, time_frac: float = 0.0) -> float:
    """Linear warm-up to 1, then cosine down to ``min_lr_ratio`` at the end of the budget: the
    progress is the larger of ``step / max_steps`` and the elapsed fraction of ``max_minutes``
    (``time_frac``), so the schedule completes whichever budget binds first."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(1, cfg.max_steps - cfg.warmup_steps)
    p = min(1.0, max((step - cfg.warmup_steps) / span, time_frac))
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p))


class _LossModule(nn.Module):
    """Puts the predictor's training loss in ``forward`` so DDP can wrap it."""

    def __init__(self, model: Predictor):
        super().__init__()
        self.model = model

    def forward(self, obs_norm, y_norm, generator=None):
        loss, logs = self.model.loss(obs_norm, y_norm, generator)
        return loss, logs


def angle_feature_index(model: Predictor) -> list[tuple[int, int]]:
    """(feature index, target index) pairs of the hip-angle channels, for offset augmentation."""
    pairs = []
    for j, side in enumerate(("l", "r")):
        if HIP_ANGLE[side] in model.feature_names:
            pairs.append((model.feature_names.index(HIP_ANGLE[side]), j))
    return pairs


def augment_offsets(obs: np.ndarray, tgt: np.ndarray, pairs, std: float, rng: np.random.Generator) -> None:
    """Add one random constant per window and side to the angle input and angle target (in place):
    the per-trial calibration offsets that differ between wearers."""
    if std <= 0:
        return
    d = rng.normal(0.0, std, size=(obs.shape[0], 2)).astype(np.float32)
    for fi, ti in pairs:
        obs[:, :, fi] += d[:, ti:ti + 1]
        tgt[:, :, ti] += d[:, ti:ti + 1]


def hip_channel_index(model: Predictor) -> tuple[list[int], list[int]]:
    """Feature columns of hip angles and of hip velocities (any kind), for the augmentations."""
    ang = [j for j, c in enumerate(model.feature_names) if c.startswith("hip_flexion_angle_")]
    vel = [j for j, c in enumerate(model.feature_names) if c.startswith("hip_flexion_velocity_")]
    return ang, vel


def augment_amplitude(obs: np.ndarray, tgt: np.ndarray, cols: tuple[list[int], list[int]], spread: float,
                      rng: np.random.Generator) -> None:
    """Scale each window's hip angles and velocities, inputs and labels alike, by one factor in
    ``[1 - spread, 1 + spread]`` (in place): wearers move with other amplitudes."""
    if spread <= 0:
        return
    g = rng.uniform(1 - spread, 1 + spread, size=(obs.shape[0], 1, 1)).astype(np.float32)
    j = cols[0] + cols[1]
    obs[:, :, j] *= g
    tgt *= g


def augment_time_warp(obs: np.ndarray, tgt: np.ndarray, feature_names: tuple[str, ...], spread: float,
                      rng: np.random.Generator) -> None:
    """Slow each window down by a factor ``s`` in ``[1 - spread, 1]`` about the present (in
    place): the joined window ``[obs; tgt]`` is resampled linearly at ``T_o - 1 + (i - T_o + 1) s``,
    which stays inside the window, and every per-second channel (velocities, gyros) is scaled by
    ``s`` so inputs and labels stay consistent (accelerations, mostly gravity here, are kept)."""
    if spread <= 0:
        return
    B, T_o, F = obs.shape
    s = rng.uniform(1 - spread, 1, size=(B, 1)).astype(np.float64)
    n = T_o + tgt.shape[1]
    pos = (T_o - 1) + (np.arange(n)[None, :] - (T_o - 1)) * s
    lo = np.clip(np.floor(pos).astype(np.int64), 0, n - 2)
    fr = (pos - lo).astype(np.float32)[:, :, None]
    bi = np.arange(B)[:, None]
    per_s = np.array([c.endswith("_rad_s") for c in feature_names])
    full_o = np.concatenate([obs, np.repeat(obs[:, -1:, :], tgt.shape[1], axis=1)], axis=1)
    full_t = np.concatenate([np.repeat(tgt[:, :1, :], T_o, axis=1), tgt], axis=1)
    wo = full_o[bi, lo] * (1 - fr) + full_o[bi, lo + 1] * fr
    wt = full_t[bi, lo] * (1 - fr) + full_t[bi, lo + 1] * fr
    sf = s.astype(np.float32)[:, :, None]
    obs[:] = wo[:, :T_o]
    obs[:, :, per_s] *= sf
    tgt[:] = wt[:, T_o:]
    tgt[:, :, 2:] *= sf


def val_rows(ws: WindowSet, n: int) -> np.ndarray:
    if len(ws) == 0:
        return np.empty(0, dtype=np.int64)
    return np.unique(np.linspace(0, len(ws) - 1, min(n, len(ws))).round().astype(np.int64))


@torch.no_grad()
def validation_loss(model: Predictor, ws: WindowSet, rows: np.ndarray, device, batch: int = 512) -> float:
    """MSE (normalised label space) of the deterministic prediction (zero noise, ``model.nfe``)."""
    was = model.training
    model.eval()
    tot, n = 0.0, 0
    for i in range(0, len(rows), batch):
        obs, tgt = ws.gather(rows[i:i + batch])
        o = model.normalize_obs(torch.from_numpy(obs).to(device))
        y = model.normalize_target(torch.from_numpy(tgt).to(device))
        tot += float((model(o) - y).pow(2).mean(dim=(1, 2)).sum())
        n += len(obs)
    model.train(was)
    return tot / max(n, 1)


def _dist_info():
    import torch.distributed as dist

    world_env = int(os.environ.get("WORLD_SIZE", "1"))
    if world_env > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_available() and dist.is_initialized():
        return True, dist.get_rank(), dist.get_world_size()
    return False, 0, 1


def _closed_form_done(model, val_ws, cfg, out_dir, extra, head_info, log) -> dict:
    """A closed-form predictor (``linear``) is fitted already: score it on validation, save."""
    device = torch.device("cpu")
    vrows = val_rows(val_ws, cfg.val_windows) if val_ws is not None else np.empty(0, dtype=np.int64)
    v = validation_loss(model, val_ws, vrows, device) if len(vrows) else float("nan")
    if out_dir is not None:
        save_predictor(model, out_dir, dict(extra, train_config=cfg.to_dict(), best_step=0, best_val=v))
    summary = {"model": model.name, "steps": 0, "stopped": "closed_form", "best_val": v, "best_step": 0,
               "val_metric": "validation MSE (normalised)", "linear_fit": head_info, "train_minutes": 0.0,
               "windows_per_s": float("nan"), "world_size": 1, "device": "cpu",
               "n_parameters": model.n_parameters(), "history": []}
    if out_dir is not None:
        (Path(out_dir) / "train_log.json").write_text(json.dumps(summary, indent=1))
    model.eval()
    return summary


def _tb_writer(out: Path | None, cfg: TrainConfig, rank: int, step: int, log):
    """The SummaryWriter of ``<out>/tb`` (None: no run folder, not rank 0, switched off, or the
    ``tensorboard`` package missing). ``purge_step`` drops events past a resumed step."""
    if out is None or rank != 0 or not cfg.tensorboard:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:  # optional at run time: the run goes on without curves
        log(f"tensorboard: not available ({e}); no training curves written")
        return None
    return SummaryWriter(log_dir=str(out / "tb"), purge_step=step if step > 0 else None)


def train_predictor(model: Predictor, train_ws: WindowSet, val_ws: WindowSet | None, cfg: TrainConfig,
                    out_dir: str | Path | None = None, extra: dict | None = None, resume: bool = False,
                    progress: bool = True, log=None, start_eval: bool = False, on_validation=None) -> dict:
    """Train ``model`` in place; returns a summary. Writes ``out_dir/model.pt`` (best weights by
    validation, plus the last training state for resume), ``out_dir/train_log.json`` and the
    TensorBoard curves in ``out_dir/tb``.
    ``start_eval``: score the starting weights first (step 0) and keep them as the best state until
    training beats them (fine-tuning: the first evaluation is the parent's).
    ``on_validation(model, step, val_loss) -> bool``: called after every validation check with the
    evaluated (EMA) weights in ``model``; True stops the run (``stopped = "pruned"``), which is how a
    hyperparameter search prunes a trial on its validation curve (under DDP every rank calls it and
    must return the same)."""
    if len(train_ws) == 0:
        raise ExotrajError("no training windows: the training segments are shorter than T_o + T_p")
    torch.set_num_threads(cfg.num_threads or os.cpu_count() or 1)
    log = log or (lambda s: print(s, file=sys.stderr))
    extra = dict(extra or {})
    head_info = None
    if model.anchor_head is not None and not resume and float(model.anchor_head.lam) == 0.0:
        from exotraj.models.head import fit_head

        c = model.config
        head_info = fit_head(model, train_ws, val_ws, **({"lambdas": c.lambdas, "max_windows": c.fit_windows}
                                                       if hasattr(c, "lambdas") else {}), log=log)
        extra["linear_fit"] = head_info
    if getattr(model, "closed_form", False):
        return _closed_form_done(model, val_ws, cfg, out_dir, extra, head_info, log)
    distributed, rank, world = _dist_info()
    device = pick_device()
    if device.type == "cuda":
        torch.cuda.set_device(device)
    model.to(device)
    model.train()
    lossmod = _LossModule(model)
    if distributed:
        from torch.nn.parallel import DistributedDataParallel as DDP

        lossmod = DDP(lossmod, device_ids=[device.index] if device.type == "cuda" else None)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    clock = {"frac": 0.0}
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg, clock["frac"]))
    shard = np.arange(len(train_ws), dtype=np.int64)[rank::world]
    rng = np.random.default_rng([cfg.seed, rank])
    gen = torch.Generator(device=device)
    gen.manual_seed(cfg.seed * 1000 + rank)
    pairs = angle_feature_index(model)
    vrows = val_rows(val_ws, cfg.val_windows) if val_ws is not None else np.empty(0, dtype=np.int64)
    hip_cols = hip_channel_index(model)
    extra["train_config"] = cfg.to_dict()
    # weight EMA: validation, the best checkpoint and the final model use the averaged weights
    params = [p for p in model.parameters() if p.requires_grad]
    ema = [p.detach().clone() for p in params] if cfg.ema > 0 else None

    step, best_val, best_step, bad, elapsed = 0, float("inf"), -1, 0, 0.0
    history: list[dict] = []
    best_state = None
    out = Path(out_dir) if out_dir is not None else None
    if resume:
        if out is None or not (out / "model.pt").exists():
            raise ExotrajError(f"--resume: no checkpoint at {out}/model.pt")
        payload = torch.load(out / "model.pt", map_location="cpu", weights_only=True)
        ts = payload.get("train_state")
        if not ts:
            raise ExotrajError(f"{out}/model.pt holds no training state to resume from")
        best_state = {k: v.clone() for k, v in payload["state_dict"].items()}
        model.load_state_dict(ts["model_state"])
        if ema is not None and ts.get("ema") is not None:
            for e, v in zip(ema, ts["ema"]):
                e.copy_(v)
        opt.load_state_dict(ts["optimizer"])
        sched.load_state_dict(ts["scheduler"])
        step, best_val, best_step, bad, elapsed = ts["step"], ts["best_val"], ts["best_step"], ts["bad"], ts["elapsed_s"]
        history = list(ts.get("history", []))
        rng.bit_generator.state = ts["np_rng"]
        gen.set_state(ts["torch_rng"])
        log(f"resume: continuing from step {step} ({elapsed / 60:.1f} min trained, best val {best_val:.4f})")
    def train_state(done: bool) -> dict:
        return {"model_state": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
                "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "step": step,
                "best_val": best_val, "best_step": best_step, "bad": bad, "elapsed_s": elapsed,
                "history": history, "np_rng": rng.bit_generator.state, "torch_rng": gen.get_state(),
                "ema": [e.detach().cpu().clone() for e in ema] if ema is not None else None, "done": done}

    def swap_ema() -> None:
        """Exchange the live weights and the EMA weights (twice = no-op)."""
        if ema is None:
            return
        with torch.no_grad():
            for p, e in zip(params, ema):
                tmp = p.detach().clone()
                p.copy_(e)
                e.copy_(tmp)

    def checkpoint(done: bool) -> None:
        if out is None or rank != 0:
            return
        live = {k: v.detach().clone() for k, v in model.state_dict().items()}
        ts = train_state(done)  # the live weights: taken before the best ones are swapped in
        if best_state is not None:
            model.load_state_dict(best_state)
        save_predictor(model, out, dict(extra, train_state=ts, best_step=best_step, best_val=best_val))
        model.load_state_dict(live)

    if start_eval and not resume and len(vrows):
        v0 = validation_loss(model, val_ws, vrows, device)
        history.append({"step": 0, "train_loss": None, "val_loss": v0, "lr": 0.0, "elapsed_s": 0.0})
        best_val, best_step = v0, 0
        best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.max_steps, initial=step, desc=model.name, file=sys.stderr, dynamic_ncols=True,
                   mininterval=1.0)
    stopped = "max_steps"
    grad_norms: list[float] = []  # measured, so the clipping threshold is not assumed
    t_start = time.perf_counter() - elapsed
    run_loss, run_n, n_windows, t_loop = 0.0, 0, 0, time.perf_counter()
    tb = _tb_writer(out, cfg, rank, step, log)
    tb_loss: list[float] = []  # the current TensorBoard logging interval
    tb_norms: list[float] = []
    try:
        while step < cfg.max_steps:
            rows = shard[rng.integers(0, len(shard), size=cfg.batch_size)]
            obs, tgt = train_ws.gather(rows)
            augment_offsets(obs, tgt, pairs, cfg.offset_aug_rad, rng)
            augment_amplitude(obs, tgt, hip_cols, cfg.amplitude_aug, rng)
            augment_time_warp(obs, tgt, model.feature_names, cfg.time_warp_aug, rng)
            o = model.normalize_obs(torch.from_numpy(obs).to(device))
            y = model.normalize_target(torch.from_numpy(tgt).to(device))
            loss, logs = lossmod(o, y, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                gnorm = float(nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip))
                grad_norms.append(gnorm)
                tb_norms.append(gnorm)
            elif tb is not None:  # no clipping: the norm only, for the curve
                tb_norms.append(float(nn.utils.clip_grad_norm_(model.parameters(), float("inf"))))
            opt.step()
            sched.step()
            step += 1
            if ema is not None:
                d = min(cfg.ema, (1 + step) / (10 + step))
                with torch.no_grad():
                    torch._foreach_lerp_(ema, [p.detach() for p in params], 1 - d)
            n_windows += cfg.batch_size
            lv = float(loss.detach())
            if not math.isfinite(lv):
                raise ExotrajError(f"{model.name}: training loss is {lv} at step {step} (try a lower --lr)")
            run_loss += lv
            run_n += 1
            tb_loss.append(lv)
            if tb is not None and step % cfg.log_every == 0:
                tb.add_scalar("train/loss", float(np.mean(tb_loss)), step)
                tb.add_scalar("train/lr", sched.get_last_lr()[0], step)
                if tb_norms:
                    tb.add_scalar("train/grad_norm", float(np.mean(tb_norms)), step)
                    clipped = np.asarray(tb_norms) > cfg.grad_clip if cfg.grad_clip > 0 else np.zeros(1)
                    tb.add_scalar("train/clipped_fraction", float(np.mean(clipped)), step)
            if step % cfg.log_every == 0:
                tb_loss, tb_norms = [], []
            elapsed = time.perf_counter() - t_start
            if cfg.max_minutes is not None:
                clock["frac"] = min(1.0, elapsed / (cfg.max_minutes * 60))
            if bar is not None:
                bar.update(1)
                if step % cfg.log_every == 0:
                    bar.set_postfix(loss=f"{run_loss / run_n:.4f}", best_val=f"{best_val:.4f}",
                                    lr=f"{sched.get_last_lr()[0]:.1e}")
            over_time = cfg.max_minutes is not None and elapsed >= cfg.max_minutes * 60
            if distributed and cfg.max_minutes is not None:
                # every rank must take the same decision, or the next all-reduce hangs
                import torch.distributed as dist

                flag = torch.tensor([1.0 if over_time else 0.0], device=device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                over_time = bool(flag.item() > 0)
            if step % cfg.val_every == 0 or step == cfg.max_steps or over_time:
                swap_ema()
                v = validation_loss(model, val_ws, vrows, device) if len(vrows) else run_loss / max(run_n, 1)
                history.append({"step": step, "train_loss": run_loss / max(run_n, 1), "val_loss": v,
                                "lr": sched.get_last_lr()[0], "elapsed_s": round(elapsed, 2)})
                run_loss, run_n = 0.0, 0
                if tb is not None:
                    tb.add_scalar("val/loss", v, step)
                if v < best_val:
                    best_val, best_step, bad = v, step, 0
                    best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
                else:
                    bad += 1
                prune = bool(on_validation(model, step, v)) if on_validation is not None else False
                swap_ema()
                checkpoint(done=False)
                if prune:
                    stopped = "pruned"
                    break
                if bad >= cfg.patience:
                    stopped = "early_stop"
                    break
            if over_time:
                stopped = "max_minutes"
                break
    finally:
        if tb is not None:
            tb.close()
        if bar is not None:
            bar.close()
    if best_state is not None:
        checkpoint(done=True)
        model.load_state_dict(best_state)
    rate = n_windows / max(time.perf_counter() - t_loop, 1e-9)
    summary = {"model": model.name, "steps": step, "stopped": stopped, "best_val": best_val, "best_step": best_step,
               "val_metric": "validation MSE (normalised)" if len(vrows) else "training loss (no validation block)",
               "linear_fit": head_info,
               "grad_norm": ({"median": float(np.median(grad_norms)), "p90": float(np.percentile(grad_norms, 90)),
                              "clipped_fraction": float(np.mean(np.asarray(grad_norms) > cfg.grad_clip)),
                              "clip": cfg.grad_clip} if grad_norms else None),
               "train_minutes": elapsed / 60, "windows_per_s": rate * world, "world_size": world,
               "device": str(device), "n_parameters": model.n_parameters(), "history": history}
    if out is not None and rank == 0:
        (out / "train_log.json").write_text(json.dumps(summary, indent=1))
    model.eval()
    return summary
