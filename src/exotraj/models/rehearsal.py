"""Rehearsal (experience replay) in fine-tuning: a share of every batch drawn from the parent's own
training data, so that a few minutes of one person at one speed do not pull the model away from
the people and speeds the parent learned (``--rehearsal SHARE``).

The parent's data is found from its checkpoint (``extra.dataset``, ``extra.train_subjects`` and
the folders in ``extra.datasets``, or ``--replay-root``) and prepared with the child's recipe;
windows are drawn uniformly over its samples and added to the training set as one-window
segments, so that a batch drawn uniformly over the training windows holds the share asked for.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from exotraj.data.multi import load_multi
from exotraj.data.preprocess import PreprocessConfig
from exotraj.data.readers import NEEDS_ROOT
from exotraj.data.windows import Segment, WindowSet
from exotraj.errors import ConfigError, DataError, ExotrajError
from exotraj.models.registry import read_payload

#: share of each fine-tuning batch rehearsed from the parent's training data when none is given,
#: chosen like the fine-tuning budget (:mod:`exotraj.models.finetune`) on the tmech people by
#: time (k = 1 minute, seed 0, ADE@40 against zero-shot Quinn 0.9625 / Zhimin 1.7072): share 0
#: gives 0.862 (3 seeds) / 1.807 (-10.4 % / +5.9 %), 0.25 0.907 / 1.736 (-5.8 % / +1.7 %), 0.5
#: 0.941 / 1.693 (-2.3 % / -0.8 %), 0.75 0.956 / 1.708 (-0.7 % / +0.0 %); 0.5 at lr 1e-3 0.967
#: on Quinn; 0.5 with 800 steps 0.941 / 1.698 (no better than 400). 0.5 is the one share better
#: than zero-shot for both people: less gain where the later data is like the first minute, no
#: loss where it is not.
FT_REHEARSAL = 0.5


def replay_segments(pool: list, n: int, window: int, rng: np.random.Generator, offset: int = 0) -> list:
    """``n`` windows of ``window`` samples drawn at random (uniform over samples) from the
    segments ``pool``, as one-window segments whose trial index is shifted by ``offset`` (the
    replay trials follow the adaptation trials in one list)."""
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
    timing = train_ws.timing
    pool = [Segment(i, 0, len(p)) for i, p in enumerate(replay)]
    rep = replay_segments(pool, rehearsal_count(len(train_ws), share), timing.obs_steps + timing.pred_steps,
                          np.random.default_rng([int(seed), 1]), offset=len(train_ws.prepared))
    ws = WindowSet(list(train_ws.prepared) + list(replay), list(train_ws.segments) + rep, timing,
                   stride=train_ws.stride)
    return ws, {"share": float(share), "replay_windows": len(rep), "adapt_windows": len(train_ws)}


def share_of(share: float | None) -> float:
    """The rehearsal share asked for, or the default (:data:`FT_REHEARSAL`) for None."""
    return FT_REHEARSAL if share is None else float(share)


def rehearsal_data(parent_run_dir, preprocess: dict, share: float | None, roots: str | None = None,
                   log=None) -> tuple[float, list, list[dict]]:
    """``(share, the parent's training trials, their record)`` for fine-tuning with rehearsal
    (:func:`parent_training_data`). ``share`` None is the default share (:data:`FT_REHEARSAL`):
    where the parent's data cannot be found it is off (share 0), saying so; a share that was
    asked for and cannot be had is an error."""
    wanted = share is not None
    share = share_of(share)
    if share <= 0:
        return 0.0, [], []
    try:
        replay, rec = parent_training_data(parent_run_dir, preprocess, roots)
    except (ConfigError, DataError) as e:  # not found, or lacking the child's input channels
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
