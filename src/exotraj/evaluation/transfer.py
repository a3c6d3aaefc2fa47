"""Transfer to a new device: zero-shot, fine-tuned and from-scratch ADE per minutes of adaptation data.

The protocol (``exotraj transfer``):

- **Recording order** per subject (:func:`recording_order`): the sidecar's ``recorded.start``
  (the import map's date and clock of each file name) where every trial has one, else the
  sidecar's ``date``/``clock`` stamps, else the files' first time stamps, else the trial keys in
  natural order (``trial_2`` before ``trial_10``); the order used and its source are written to
  the result (``adaptation.order``).
- **Test data** never meets adaptation data. ``by-subject``: the test subjects are others than
  the adaptation subjects. ``by-time``: within each adaptation subject, the last
  ``test_fraction`` of their recording (in recording order) is the test data; the adaptation
  pool ends ``gap_s`` before it, so that neither the observation window nor the zero-phase
  label filter reaches across, and the disjointness check enforces that gap.
- **Adaptation data** for ``k`` minutes is the FIRST ``k`` minutes of each adaptation subject's
  pool (``all``: the whole pool). Each subject's minutes give their own validation blocks
  (:func:`train_val`): every ``round(1 / val_fraction)``-th block of ``val_block_s`` seconds,
  spread over the minutes, ``SplitConfig.guard_s`` apart from training data; they serve early
  stopping and the anchored head's ridge strength.
- **Modes**: ``zero-shot`` (the source model as it is, once), ``fine-tuned`` (initialised from
  the source, :mod:`exotraj.models.finetune`; its first evaluation is the source's and stays
  the best state until training beats it; optionally the linear part refitted toward the
  source's and an L2-SP penalty) and ``from-scratch`` (the source's architecture, freshly
  initialised) with the same training budget on the same minutes
  (:func:`~exotraj.models.finetune.finetune_budget` unless set).
- **Seeds**: every trained row runs once per seed; its ``ade`` is the mean over seeds and
  ``ade_std`` the sample spread (0 for one seed), as in ``exotraj compare``; ``per_seed`` keeps
  each run. The zero-shot row is deterministic at its NFE: ``ade_std`` is zeros, ``seeds`` empty.
- Every row's ``ade`` is :func:`exotraj.models.metrics.all_metrics`'s ``ade`` on the test
  windows, the same object as ``exotraj evaluate``'s, and every row runs at one NFE: ``--nfe``,
  else the source checkpoint's (:func:`exotraj.models.legacy.saved_nfe`), in each row's and the
  result's ``nfe``.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from exotraj.data.preprocess import PreparedTrial
from exotraj.data.splits import SplitConfig, segment_record
from exotraj.data.windows import Segment, WindowSet
from exotraj.errors import ConfigError, ExotrajError
from exotraj.validation import in_range, nonnegative, positive, positive_int, validate_fields

SPLITS = ("by-subject", "by-time")
MODES = ("zero-shot", "fine-tuned", "from-scratch")
ALL = "all"


@dataclass(frozen=True)
class TransferConfig:
    """How adaptation and test data are drawn, and what is trained on them."""

    adapt_minutes: tuple = (0, 1, 2, 5)
    split: str = "by-subject"
    test_fraction: float = in_range(0.4, 0, 1, closed="()")
    gap_s: float = nonnegative(5.0, unit=" s")
    val_fraction: float = in_range(0.2, 0, 0.5, closed="()")
    val_block_s: float = positive(5.0, unit=" s")
    stride: int = positive_int(10)
    max_windows: int | None = None
    freeze_encoder: bool = False
    refit_normalization: bool = False
    finetune_lr: float | None = None
    refit_toward_parent: bool = False
    l2sp: float = nonnegative(0.0)
    #: share of each fine-tuning batch from the source's own training data (None: the default
    #: share, :data:`~exotraj.models.rehearsal.FT_REHEARSAL`, off with a note where that data is
    #: not found); ``replay_root``: its folders (None: those the source recorded)
    rehearsal: float | None = None
    replay_root: str | None = None
    nfe: int | None = None
    seeds: tuple = ()
    modes: tuple = MODES

    def __post_init__(self):
        if self.split not in SPLITS:
            raise ConfigError(f"transfer split must be one of {SPLITS}, got {self.split!r}")
        ks = []
        for k in self.adapt_minutes:
            if k == ALL:
                ks.append(ALL)
                continue
            try:
                v = float(k)
            except (TypeError, ValueError):
                raise ConfigError(f"--adapt-minutes: expected numbers >= 0 or 'all', got {k!r}") from None
            if not v >= 0:
                raise ConfigError(f"--adapt-minutes: expected numbers >= 0 or 'all', got {k!r}")
            ks.append(int(v) if v == int(v) else v)
        if not ks:
            raise ConfigError("--adapt-minutes: give at least one value (0 = zero-shot)")
        object.__setattr__(self, "adapt_minutes", tuple(ks))
        object.__setattr__(self, "seeds", tuple(int(x) for x in self.seeds))
        if self.nfe is not None and (int(self.nfe) != self.nfe or self.nfe < 1):
            raise ConfigError(f"--nfe: expected an integer >= 1, got {self.nfe!r}")
        bad = [m for m in self.modes if m not in MODES]
        if bad:
            raise ConfigError(f"transfer modes must be in {MODES}, got {bad}")
        if self.rehearsal is not None and not 0 <= self.rehearsal < 1:
            raise ConfigError(f"--rehearsal: expected a share in [0, 1), got {self.rehearsal!r}")
        validate_fields(self)

    def to_dict(self) -> dict:
        return asdict(self)


# -- the data plan ----------------------------------------------------------------------------------
#: where a trial's start time came from, best first (see :func:`recording_order`)
ORDER_SOURCES = ("recorded-start", "sidecar-clock", "first-time-stamp", "trial-key")


def _natural_key(s: str) -> list:
    """``trial_2`` before ``trial_10``: digit runs compare as numbers."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.findall(r"\d+|\D+", s)]


def _sidecar_clock(path: Path) -> float | None:
    """Seconds since the epoch of the sidecar's ``date`` (YYYYMMDD) and ``clock`` (HHMMSS or HHMM)
    fields -- the import map's path fields -- or None when either is absent or not a full stamp
    (a truncated clock such as ``1094`` does not say which digits are missing)."""
    import datetime as _dt

    side = path.with_suffix(".json")
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    date, clock = str(meta.get("date") or ""), str(meta.get("clock") or "")
    if not (len(date) == 8 and date.isdigit() and len(clock) in (4, 6) and clock.isdigit()):
        return None
    try:
        t = _dt.datetime.strptime(date + clock.ljust(6, "0"), "%Y%m%d%H%M%S")
    except ValueError:
        return None
    return t.replace(tzinfo=_dt.timezone.utc).timestamp()


def _first_time_stamp(path: Path) -> float | None:
    """The data file's first ``time_s`` value (None without a readable file or column)."""
    import pandas as pd

    try:
        if path.suffix == ".parquet":
            t = pd.read_parquet(path, columns=["time_s"])["time_s"]
        elif path.suffix == ".csv":
            t = pd.read_csv(path, usecols=["time_s"], nrows=1)["time_s"]
        else:
            return None
    except (OSError, ValueError, KeyError, ImportError):
        return None
    return float(t.iloc[0]) if len(t) and np.isfinite(t.iloc[0]) else None


def recording_order(P: list[PreparedTrial], subject: str) -> list[dict]:
    """The subject's trials in recording order, each ``{"index", "key", "start", "source",
    "recorded"}``.

    The start time is, for every trial of the subject alike (clocks of different kinds are never
    compared): the sidecar's ``recorded.start`` where every trial has one (``recorded-start``,
    the local wall-clock time as seconds since the epoch read as UTC; ``exotraj data import``
    takes it from the file name's date and clock); else the sidecar's ``date``/``clock`` fields
    where every trial has a full stamp (``sidecar-clock``); else the data file's first ``time_s``
    where every trial has one and they are not all equal (``first-time-stamp``; a file that
    restarts its clock at 0 says nothing about the order); else the trial key in natural order
    (``trial-key``, digits as numbers; ``start`` is then the rank). Ties keep the key order.
    ``recorded`` is each trial's sidecar ``recorded`` object (None without one), so that a
    subject whose order fell back shows which trial lacks a start and why."""
    import datetime as _dt

    from exotraj.data.readers.open_format import read_recorded

    idx = sorted((i for i, p in enumerate(P) if p.trial.subject == subject),
                 key=lambda i: _natural_key(P[i].trial.key))
    paths = [Path(P[i].trial.source) if P[i].trial.source else None for i in idx]
    starts, source = None, "trial-key"
    recorded: list[dict | None] = [None] * len(idx)
    if idx and all(p is not None and p.is_file() for p in paths):
        for j, p in enumerate(paths):
            try:
                recorded[j] = read_recorded(p)
            except ExotrajError:  # not an open-format sidecar: no recorded start
                recorded[j] = None
        if all(r is not None and r["start"] for r in recorded):
            # Wall-clock times of one logger: read as UTC so no time-zone shift (DST) reorders them.
            starts = [_dt.datetime.fromisoformat(r["start"]).replace(tzinfo=_dt.timezone.utc).timestamp()
                      for r in recorded]
            source = "recorded-start"
        else:
            clocks = [_sidecar_clock(p) for p in paths]
            if all(c is not None for c in clocks):
                starts, source = clocks, "sidecar-clock"
            else:
                first = [_first_time_stamp(p) for p in paths]
                if all(f is not None for f in first) and len(set(first)) > 1:
                    starts, source = first, "first-time-stamp"
    if starts is None:
        starts = [float(r) for r in range(len(idx))]
    order = sorted(range(len(idx)), key=lambda j: (starts[j], j))
    return [{"index": idx[j], "key": P[idx[j]].trial.key, "start": starts[j], "source": source,
             "recorded": recorded[j]} for j in order]


def timeline(P: list[PreparedTrial], subject: str) -> list[int]:
    """The subject's trial indices in recording order (:func:`recording_order`)."""
    return [o["index"] for o in recording_order(P, subject)]


def _subjects(P: list[PreparedTrial]) -> list[str]:
    return sorted({p.trial.subject for p in P})


def plan(P: list[PreparedTrial], adapt_subjects: list[str], test_subjects: list[str], cfg: TransferConfig,
         rate_hz: float) -> tuple[dict[str, list[Segment]], list[Segment]]:
    """The adaptation pool per adaptation subject and the test segments."""
    have = _subjects(P)
    for role, names in (("adaptation", adapt_subjects), ("test", test_subjects)):
        missing = [s for s in names if s not in have]
        if missing:
            raise ConfigError(f"{role} subject(s) {missing} not in the dataset (it has: {', '.join(have)})")
    if not adapt_subjects:
        raise ConfigError("--adapt-subjects: name at least one adaptation subject")
    pools: dict[str, list[Segment]] = {}
    test: list[Segment] = []
    if cfg.split == "by-subject":
        if not test_subjects:
            raise ConfigError("--test-subjects: name at least one test subject (or use --split by-time)")
        both = sorted(set(adapt_subjects) & set(test_subjects))
        if both:
            raise ConfigError(f"subject(s) {both} are both adaptation and test subjects; with --split by-subject "
                              f"they must differ (use --split by-time to test within a person)")
        for s in adapt_subjects:
            pools[s] = [Segment(i, 0, len(P[i])) for i in timeline(P, s)]
        test = [Segment(i, 0, len(P[i])) for s in test_subjects for i in timeline(P, s)]
        return pools, test
    if test_subjects and sorted(test_subjects) != sorted(adapt_subjects):
        raise ConfigError(f"--split by-time tests on the adaptation subjects' own later data; --test-subjects "
                          f"{test_subjects} differs from --adapt-subjects {adapt_subjects}")
    gap = int(round(cfg.gap_s * rate_hz))
    for s in adapt_subjects:
        idx = timeline(P, s)
        total = sum(len(P[i]) for i in idx)
        cut = int(round((1 - cfg.test_fraction) * total))
        pool, pos = [], 0
        for i in idx:
            n = len(P[i])
            a, b = pos, pos + n  # this trial's span on the subject's timeline
            if a < cut - gap:
                pool.append(Segment(i, 0, min(n, cut - gap - a)))
            if b > cut:
                test.append(Segment(i, max(0, cut - a), n))
            pos = b
        pools[s] = pool
    return pools, test


def first_minutes(P: list[PreparedTrial], pool: list[Segment], minutes, rate_hz: float, subject: str,
                  ) -> list[Segment]:
    """The first ``minutes`` of the pool, in order (``"all"``: the whole pool)."""
    if minutes == ALL:
        return list(pool)
    need = int(round(float(minutes) * 60 * rate_hz))
    have = sum(s.stop - s.start for s in pool)
    if need > have:
        raise ConfigError(f"--adapt-minutes {minutes}: subject {subject} has only {have / rate_hz / 60:.2f} min of "
                          f"adaptation data (before the test part)")
    out, left = [], need
    for s in pool:
        if left <= 0:
            break
        take = min(left, s.stop - s.start)
        out.append(Segment(s.trial, s.start, s.start + take))
        left -= take
    return out


def _on_segments(segs: list[Segment], spans: list[tuple[int, int]]) -> list[Segment]:
    """The parts of the ordered segments that fall in ``spans`` (intervals on their concatenated
    timeline)."""
    out, pos = [], 0
    for s in segs:
        n = s.stop - s.start
        for a, b in spans:
            lo, hi = max(a, pos), min(b, pos + n)
            if hi > lo:
                out.append(Segment(s.trial, s.start + lo - pos, s.start + hi - pos))
        pos += n
    return out


def train_val(segs: list[Segment], val_fraction: float, guard: int, block: int) -> tuple[list[Segment], list[Segment]]:
    """One subject's (ordered) adaptation segments split into training and validation: the
    timeline is cut into blocks of ``block`` samples and every ``round(1 / val_fraction)``-th
    block (the middle one of each group) is validation, so the validation block spreads over all
    of the adaptation minutes (walking speeds and sessions alike) instead of being their end.
    ``guard`` samples on both sides of every validation block belong to neither, so no training
    window's inputs or zero-phase filtered labels reach into validation. Fewer than one group of
    blocks: the blocks shrink so that there is one."""
    total = sum(s.stop - s.start for s in segs)
    every = max(2, int(round(1 / val_fraction)))
    block = max(1, min(block, total // every))
    val_spans, train_spans, pos = [], [], 0
    for j in range(-(-total // block)):
        a, b = j * block, min(total, (j + 1) * block)
        if j % every == every // 2:
            val_spans.append((a, b))
    for a, b in val_spans:
        if a - guard > pos:
            train_spans.append((pos, a - guard))
        pos = b + guard
    if pos < total:
        train_spans.append((pos, total))
    return _on_segments(segs, train_spans), _on_segments(segs, val_spans)


def check_disjoint(P: list[PreparedTrial], adapt: list[Segment], test: list[Segment], min_gap: int = 0) -> None:
    """Refuse adaptation and test segments that share a sample (or come closer than ``min_gap``
    samples within a trial)."""
    for a in adapt:
        for t in test:
            if a.trial == t.trial and a.start < t.stop + min_gap and t.start < a.stop + min_gap:
                raise ExotrajError(f"adaptation samples [{a.start}, {a.stop}) and test samples [{t.start}, {t.stop}) "
                                   f"of trial {P[a.trial].trial.key} overlap or are closer than {min_gap} samples")


def _minutes(segs: list[Segment], rate_hz: float) -> float:
    return sum(s.stop - s.start for s in segs) / rate_hz / 60


# -- the runs -----------------------------------------------------------------------------------------
@dataclass
class TransferData:
    """Prepared trials for the source's inputs (zero-shot) and for the adaptation features."""

    source: list[PreparedTrial]
    adapt: list[PreparedTrial]
    features: tuple[str, ...]
    adapt_preprocess: dict = field(default_factory=dict)
    dataset: str | None = None
    #: the source's own training trials on the adaptation features (rehearsal; empty: not loaded)
    replay: list[PreparedTrial] = field(default_factory=list)
    replay_record: list[dict] = field(default_factory=list)


def load_transfer_data(source_dir: str | Path, dataset: str, root=None, subjects=None,
                       features: str | None = None) -> TransferData:
    """The ``dataset``'s trials (of ``subjects``) prepared with the source model's recipe, and
    with that recipe on ``features`` for the adapted models (None: the source's features)."""
    from exotraj.data.preprocess import PreprocessConfig, load_prepared
    from exotraj.models.registry import read_payload

    payload = read_payload(source_dir)
    src_prep = payload.get("preprocess")
    if not src_prep:
        raise ConfigError(f"{source_dir}: the model holds no pre-processing recipe (retrain it with this exotraj)")
    P_src, _ = load_prepared(dataset, root, subjects=subjects, preprocess=src_prep)
    adapt_prep = dict(src_prep)
    if features:
        adapt_prep["features"] = features
    adapt_cfg = PreprocessConfig.from_dict(adapt_prep)
    if adapt_cfg.feature_names == tuple(payload["feature_names"]):
        P_new = P_src
    else:
        P_new, _ = load_prepared(dataset, root, subjects=subjects, preprocess=adapt_cfg.to_dict())
    return TransferData(source=P_src, adapt=P_new, features=adapt_cfg.feature_names,
                        adapt_preprocess=adapt_cfg.to_dict(), dataset=dataset)


def _score(model, P, test, stride, max_windows) -> dict:
    from exotraj.models.evaluate import evaluate_windows

    ws = WindowSet(P, test, model.timing, stride=stride)
    m = evaluate_windows(model, ws, max_windows=max_windows)
    if not m.get("n_windows"):
        raise ExotrajError("no test windows: the test segments are shorter than T_o + T_p")
    return {"ade": m["ade"], "n_windows": m["n_windows"], "nfe": int(model.nfe)}


def _train_summary(s: dict) -> dict:
    keys = ("steps", "stopped", "best_val", "best_step", "train_minutes", "n_parameters")
    out = {k: s.get(k) for k in keys}
    h = s.get("history") or []
    out["first_val"] = h[0]["val_loss"] if h else None
    return out


def _ade_stats(ades: list[dict]) -> tuple[dict, dict]:
    """Mean and sample spread (std, ddof 1; 0 for one seed, as ``exotraj compare``) over seeds of
    the ``ade`` objects, per group and horizon."""
    mean, std = {}, {}
    for grp, by_h in ades[0].items():
        mean[grp], std[grp] = {}, {}
        for h in by_h:
            v = np.array([a[grp][h] for a in ades], dtype=np.float64)
            mean[grp][h] = float(v.mean())
            std[grp][h] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
    return mean, std


def _zeros_like(ade: dict) -> dict:
    return {g: {h: 0.0 for h in by_h} for g, by_h in ade.items()}


def _rehearsal_data(source_dir, data: TransferData, cfg: TransferConfig, log) -> float:
    """The rehearsal share of the fine-tuned rows, with the source's training data loaded into
    ``data`` once when it is needed and not there yet (see :class:`TransferConfig`)."""
    from exotraj.models.rehearsal import rehearsal_data, share_of

    if "fine-tuned" not in cfg.modes or all(k == 0 for k in cfg.adapt_minutes):
        return 0.0
    if data.replay:
        return share_of(cfg.rehearsal)
    share, data.replay, data.replay_record = rehearsal_data(source_dir, data.adapt_preprocess, cfg.rehearsal,
                                                            cfg.replay_root, log)
    return share


def run_transfer(source_dir: str | Path, data: TransferData, adapt_subjects: list[str], test_subjects: list[str],
                 cfg: TransferConfig, tcfg, out_dir: str | Path | None = None, log=print,
                 given: frozenset = frozenset()) -> dict:
    """Zero-shot, fine-tuned and from-scratch rows (see the module docstring); returns the result.

    ``given``: the :class:`~exotraj.models.train.TrainConfig` fields the user set; the others of
    the fine-tuned and from-scratch budgets are :func:`~exotraj.models.finetune.finetune_budget`'s
    for the adaptation minutes (from scratch at ``tcfg``'s learning rate)."""
    from exotraj.models.finetune import (FT_LR, add_l2sp, build_finetune, finetune_budget, parent_config,
                                         refit_head_toward_parent)
    from exotraj.models.rehearsal import rehearsal_windows
    from exotraj.models.legacy import saved_nfe
    from exotraj.models.registry import build_predictor, load_predictor, read_payload
    from exotraj.models.train import fit_normalizer, seed_everything, train_predictor

    source = load_predictor(source_dir)
    payload = read_payload(source_dir)
    name, preset, conf, timing = parent_config(source_dir)
    # one NFE for every row (zero-shot, fine-tuned, from scratch): --nfe, else the source's
    nfe = int(cfg.nfe) if cfg.nfe is not None else saved_nfe(payload)
    source.nfe = nfe
    rate = timing.rate_hz
    P = data.adapt
    if [len(p) for p in data.source] != [len(p) for p in P]:
        raise ExotrajError("the source-feature and adaptation-feature trials differ in length")
    pools, test = plan(P, adapt_subjects, test_subjects, cfg, rate)
    guard = int(round(SplitConfig().guard_s * rate))
    gap = 0 if cfg.split == "by-subject" else int(round(cfg.gap_s * rate))
    block = int(round(cfg.val_block_s * rate))
    seeds = list(cfg.seeds) or [tcfg.seed]
    feats = tuple(data.features)
    rows: list[dict] = []
    adapt_record: dict = {"order": {s: recording_order(P, s) for s in adapt_subjects}}
    share = _rehearsal_data(source_dir, data, cfg, log)
    adapt_record["rehearsal"] = {"share": share, "data": data.replay_record if share else None}
    out = Path(out_dir) if out_dir is not None else None
    base = {"test_subjects": sorted({P[s.trial].trial.subject for s in test}), "split": cfg.split}
    for k in cfg.adapt_minutes:
        if k == 0:
            if "zero-shot" in cfg.modes:
                r = _score(source, data.source, test, cfg.stride, cfg.max_windows)
                # deterministic at a given NFE (zero noise): no spread over seeds
                rows.append(dict(base, adapt_minutes=0, mode="zero-shot", **r, ade_std=_zeros_like(r["ade"]),
                                 seeds=[], adapt_minutes_actual=0.0, all_data=False, source=str(source_dir)))
                log(f"k=0 zero-shot: ADE {r['ade']['combined']['40']:.4f} ({r['n_windows']} windows)")
            continue
        segs, tr, va = [], [], []
        for subj in adapt_subjects:
            mine = first_minutes(P, pools[subj], k, rate, subj)
            t_s, v_s = train_val(mine, cfg.val_fraction, guard, block)
            if not len(WindowSet(P, v_s, timing, stride=5)):
                raise ExotrajError(f"--adapt-minutes {k}: subject {subj}'s validation blocks hold no window of "
                                   f"T_o + T_p = {timing.obs_steps + timing.pred_steps} samples (raise "
                                   f"--val-block-s, now {cfg.val_block_s} s)")
            segs += mine
            tr += t_s
            va += v_s
        check_disjoint(P, tr, va, min_gap=guard)
        check_disjoint(P, tr + va, test, min_gap=gap)  # by time: --gap-s between adaptation and test data
        tr_ws, va_ws = WindowSet(P, tr, timing, stride=1), WindowSet(P, va, timing, stride=5)
        if len(tr_ws) == 0 or len(va_ws) == 0:
            raise ExotrajError(f"--adapt-minutes {k}: too little data for a training and a validation window "
                               f"(T_o + T_p = {timing.obs_steps + timing.pred_steps} samples each)")
        actual = _minutes(segs, rate)
        per_subject = actual / len(adapt_subjects)
        adapt_record[str(k)] = {"minutes": actual, "train": segment_record(P, tr), "val": segment_record(P, va)}
        for mode in ("fine-tuned", "from-scratch"):
            if mode not in cfg.modes:
                continue
            runs = []
            for seed in seeds:
                t0 = replace(tcfg, seed=seed)
                seed_everything(seed)
                norm = fit_normalizer(tr_ws)
                if mode == "fine-tuned":
                    model, parent = build_finetune(source_dir, feats, norm, freeze_encoder=cfg.freeze_encoder,
                                                   refit_normalization=cfg.refit_normalization)
                    # --finetune-lr, else --lr where given, else the fine-tuning default
                    lr = cfg.finetune_lr or (None if "lr" in given else FT_LR)
                    t = finetune_budget(t0, per_subject, given, lr=lr)
                    extra = {"parent": parent}
                    if cfg.refit_toward_parent and parent["linear_head"] == "parent":
                        extra["linear_refit"] = refit_head_toward_parent(model, tr_ws, va_ws, log=log)
                    add_l2sp(model, cfg.l2sp)
                    fit_ws = tr_ws
                    if share > 0:
                        fit_ws, info = rehearsal_windows(tr_ws, data.replay, share, seed)
                        extra["rehearsal"] = dict(info, data=data.replay_record)
                else:
                    model = build_predictor(name, preset or "cpu", timing, feats, norm, **conf)
                    t, extra = finetune_budget(t0, per_subject, given, lr=None), {}
                    fit_ws = tr_ws
                model.nfe = nfe
                extra.update(preprocess=data.adapt_preprocess, dataset=data.dataset,
                             train_subjects=list(adapt_subjects), adapt_minutes=k)
                rd = out / (f"{mode}_{k}min" + (f"_s{seed}" if len(seeds) > 1 else "")) if out is not None else None
                s = train_predictor(model, fit_ws, va_ws, t, rd, extra=extra, progress=False, log=log,
                                    start_eval=mode == "fine-tuned")
                model.nfe = nfe
                r = _score(model, P, test, cfg.stride, cfg.max_windows)
                runs.append({"seed": seed, "ade": r["ade"], "train": _train_summary(s),
                             "run_dir": str(rd) if rd is not None else None, "n_windows": r["n_windows"],
                             "nfe": r["nfe"], "train_config": t.to_dict()})
                log(f"k={k} {mode} seed {seed}: ADE {r['ade']['combined']['40']:.4f} after {s['steps']} steps "
                    f"({s['train_minutes']:.2f} min, best step {s['best_step']})")
            mean, std = _ade_stats([x["ade"] for x in runs])
            row = dict(base, adapt_minutes=k if k != ALL else round(actual, 3), mode=mode, ade=mean, ade_std=std,
                       n_windows=runs[0]["n_windows"], nfe=nfe, seeds=seeds, per_seed=runs,
                       adapt_minutes_actual=actual, all_data=k == ALL, train=runs[0]["train"],
                       run_dir=runs[0]["run_dir"], source=str(source_dir))
            rows.append(row)
    extra = payload.get("extra") or {}
    return {"source": {"run_dir": str(source_dir), "model": name, "preset": preset,
                       "feature_names": list(source.feature_names), "dataset": extra.get("dataset"),
                       "train_subjects": extra.get("train_subjects"), "git_commit": payload.get("git_commit")},
            "features": list(feats), "adapt_subjects": list(adapt_subjects), "test_subjects": base["test_subjects"],
            "split": cfg.split, "nfe": nfe, "seeds": seeds, "config": cfg.to_dict(), "train_config": tcfg.to_dict(),
            "test_segments": segment_record(P, test), "test_minutes": _minutes(test, rate),
            "adaptation": adapt_record, "rows": rows}


# -- reporting ----------------------------------------------------------------------------------------
def _fmt(x, nd=4):
    return "—" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def markdown_table(res: dict) -> str:
    hdr = ("| adapt min | mode | ADE T_p=20 | ADE T_p=40 | angle ADE 40 (rad) | velocity ADE 40 (rad/s) | "
           "test windows | train steps | train min |")
    lines = [hdr, "|" + "---|" * 9]
    for r in res["rows"]:
        a, t = r["ade"], r.get("train") or {}
        sd = r.get("ade_std") if len(r.get("seeds") or []) > 1 else None

        def f(g, h):  # mean ± spread over seeds where there are several
            return _fmt(a[g].get(h)) + (f" ± {_fmt(sd[g].get(h))}" if sd else "")

        k = f"{r['adapt_minutes']} (all)" if r.get("all_data") else str(r["adapt_minutes"])
        lines.append("| " + " | ".join([k, r["mode"], f("combined", "20"), f("combined", "40"),
                                        f("angle", "40"), f("velocity", "40"),
                                        str(r["n_windows"]), str(t.get("steps", "—")),
                                        _fmt(t.get("train_minutes"), 2) if t else "—"]) + " |")
    return "\n".join(lines)


def plot_learning_curve(res: dict, png: str | Path, horizon: str = "40") -> Path:
    from exotraj.evaluation.figures import pyplot, save_figure

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4))
    for mode, style in (("fine-tuned", "o-"), ("from-scratch", "s--")):
        pts = sorted((r["adapt_minutes_actual"], r["ade"]["combined"][horizon]) for r in res["rows"] if r["mode"] == mode)
        if pts:
            ax.plot(*zip(*pts), style, label=mode)
    zs = [r["ade"]["combined"][horizon] for r in res["rows"] if r["mode"] == "zero-shot"]
    if zs:
        ax.axhline(zs[0], color="k", ls=":", label="zero-shot")
    ax.set_xlabel("adaptation data (minutes)")
    ax.set_ylabel(f"ADE, T_p = {horizon} (combined)")
    ax.set_title(f"{res['source']['model']} -> {', '.join(res['test_subjects'])} ({res['split']})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, png, dpi=120)


def write_json(res: dict, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
