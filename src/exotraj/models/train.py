"""Training runner: random-window batches, AdamW, warm-up + cosine schedule, early stopping on a
validation block, progress bar, resumable checkpoints; single process or DDP (``torchrun``).

Distributed: when ``WORLD_SIZE > 1`` is set (``torchrun``) or a process group is already
initialised, the loss module is wrapped in DistributedDataParallel and each rank draws its
batches from its own shard of the training windows (``rows[rank::world]``); only rank 0 writes.
"""

from __future__ import annotations

import copy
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
from exotraj.data.windows import Segment, WindowSet
from exotraj.errors import ConfigError, ExotrajError
from exotraj.models.base import Predictor
from exotraj.models.registry import save_predictor


@dataclass(frozen=True)
class TrainConfig:
    """The training budget and optimiser. A run stops at ``max_steps``, after ``max_minutes``
    (if set) or when the validation loss has not improved for ``patience`` checks."""

    max_steps: int = 3000
    max_minutes: float | None = None
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    val_every: int = 250
    val_windows: int = 2048
    patience: int = 8
    seed: int = 0
    offset_aug_rad: float = 0.0
    num_threads: int | None = None
    log_every: int = 10

    def __post_init__(self):
        for n in ("max_steps", "batch_size", "val_every", "val_windows", "patience", "log_every"):
            v = getattr(self, n)
            if not isinstance(v, int) or v < 1:
                raise ConfigError(f"train.{n} must be a positive integer, got {v!r}")
        if self.warmup_steps < 0:
            raise ConfigError(f"train.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ConfigError(f"train.max_minutes must be > 0, got {self.max_minutes}")
        if not self.lr > 0:
            raise ConfigError(f"train.lr must be > 0, got {self.lr}")
        if self.weight_decay < 0 or not 0 <= self.min_lr_ratio <= 1 or self.offset_aug_rad < 0:
            raise ConfigError("train.weight_decay and offset_aug_rad must be >= 0, min_lr_ratio in [0, 1]")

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


def train_predictor(model: Predictor, train_ws: WindowSet, val_ws: WindowSet | None, cfg: TrainConfig,
                    out_dir: str | Path | None = None, extra: dict | None = None, resume: bool = False,
                    progress: bool = True, log=None) -> dict:
    """Train ``model`` in place; returns a summary. Writes ``out_dir/model.pt`` (best weights by
    validation, plus the last training state for resume) and ``out_dir/train_log.json``."""
    if len(train_ws) == 0:
        raise ExotrajError("no training windows: the training segments are shorter than T_o + T_p")
    torch.set_num_threads(cfg.num_threads or os.cpu_count() or 1)
    distributed, rank, world = _dist_info()
    device = pick_device()
    if device.type == "cuda":
        torch.cuda.set_device(device)
    log = log or (lambda s: print(s, file=sys.stderr))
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
    extra = dict(extra or {})
    extra["train_config"] = cfg.to_dict()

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
                "done": done}

    def checkpoint(done: bool) -> None:
        if out is None or rank != 0:
            return
        live = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if best_state is not None:
            model.load_state_dict(best_state)
        save_predictor(model, out, dict(extra, train_state=train_state(done), best_step=best_step,
                                         best_val=best_val))
        model.load_state_dict(live)

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.max_steps, initial=step, desc=model.name, file=sys.stderr, dynamic_ncols=True,
                   mininterval=1.0)
    stopped = "max_steps"
    t_start = time.perf_counter() - elapsed
    run_loss, run_n, n_windows, t_loop = 0.0, 0, 0, time.perf_counter()
    while step < cfg.max_steps:
        rows = shard[rng.integers(0, len(shard), size=cfg.batch_size)]
        obs, tgt = train_ws.gather(rows)
        augment_offsets(obs, tgt, pairs, cfg.offset_aug_rad, rng)
        o = model.normalize_obs(torch.from_numpy(obs).to(device))
        y = model.normalize_target(torch.from_numpy(tgt).to(device))
        loss, logs = lossmod(o, y, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        step += 1
        n_windows += cfg.batch_size
        lv = float(loss.detach())
        if not math.isfinite(lv):
            raise ExotrajError(f"{model.name}: training loss is {lv} at step {step} (try a lower --lr)")
        run_loss += lv
        run_n += 1
        elapsed = time.perf_counter() - t_start
        if cfg.max_minutes is not None:
            clock["frac"] = min(1.0, elapsed / (cfg.max_minutes * 60))
        if bar is not None:
            bar.update(1)
            if step % cfg.log_every == 0:
                bar.set_postfix(loss=f"{run_loss / run_n:.4f}", best_val=f"{best_val:.4f}", lr=f"{sched.get_last_lr()[0]:.1e}")
        over_time = cfg.max_minutes is not None and elapsed >= cfg.max_minutes * 60
        if step % cfg.val_every == 0 or step == cfg.max_steps or over_time:
            v = validation_loss(model, val_ws, vrows, device) if len(vrows) else run_loss / max(run_n, 1)
            history.append({"step": step, "train_loss": run_loss / max(run_n, 1), "val_loss": v,
                            "lr": sched.get_last_lr()[0], "elapsed_s": round(elapsed, 2)})
            run_loss, run_n = 0.0, 0
            if v < best_val:
                best_val, best_step, bad = v, step, 0
                best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
            else:
                bad += 1
            checkpoint(done=False)
            if bad >= cfg.patience:
                stopped = "early_stop"
                break
        if over_time:
            stopped = "max_minutes"
            break
    if bar is not None:
        bar.close()
    if best_state is not None:
        checkpoint(done=True)
        model.load_state_dict(best_state)
    rate = n_windows / max(time.perf_counter() - t_loop, 1e-9)
    summary = {"model": model.name, "steps": step, "stopped": stopped, "best_val": best_val, "best_step": best_step,
               "train_minutes": elapsed / 60, "windows_per_s": rate * world, "world_size": world,
               "device": str(device), "n_parameters": model.n_parameters(), "history": history}
    if out is not None and rank == 0:
        (out / "train_log.json").write_text(json.dumps(summary, indent=1))
    model.eval()
    return summary
