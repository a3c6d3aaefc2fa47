"""Subject-wise splits (SPEC section 3): InDist, CrossSub, leave-one-subject-out.

- InDist: 5 % of each training subject's samples held out as contiguous blocks (several
  seconds each, in seeded trials at seeded positions); training windows come from what is
  left on either side, so no window straddles a block boundary and no sample is shared.
- A validation block for early stopping is held out the same way from the training part.
- CrossSub: all windows of subjects never seen in training.
- LOSO: one fold per subject.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from exotraj.data.preprocess import PreparedTrial
from exotraj.data.windows import Segment
from exotraj.errors import ConfigError, ExotrajError
from exotraj.validation import in_range, nonnegative, positive, validate_fields


@dataclass(frozen=True)
class SplitConfig:
    """``guard_s``: samples left out on both sides of every held-out block, so that the
    zero-phase label filter (which reads both ways) never carries a held-out sample into a
    training label; 0.15 s covers the default 12 Hz, order-2 label filter, whose impulse response
    falls below 1e-3 of its peak within 30 samples (150 ms at 200 Hz) each way.

    ``short_subjects``: what a training subject whose recording is shorter than one held-out
    block (with its guards) gets: ``refuse`` (an error naming it) or ``train`` (all of it trains,
    nothing of it is held out, with a warning): training on several datasets meets such
    fragments (trq-estimation has a 3 s subject)."""

    indist_fraction: float = in_range(0.05, 0, 0.5)
    val_fraction: float = in_range(0.05, 0, 0.5)
    block_s: float = positive(6.0, unit=" s")
    seed: int = 0
    guard_s: float = nonnegative(0.15, unit=" s")
    short_subjects: str = "refuse"

    def __post_init__(self) -> None:
        if self.short_subjects not in ("refuse", "train"):
            raise ConfigError(f"split.short_subjects must be refuse or train, got {self.short_subjects!r}")
        validate_fields(self, "split")


@dataclass
class Split:
    """Segments of the prepared trial list for training, validation and the test sets."""

    name: str
    train: list[Segment]
    val: list[Segment]
    test: dict[str, list[Segment]] = field(default_factory=dict)
    train_subjects: list[str] = field(default_factory=list)


def _carve(prepared: list[PreparedTrial], trials: list[int], fraction: float, block: int,
           rng: np.random.Generator, taken: dict[int, list[tuple[int, int]]], guard: int, what: str,
           subject: str, short_ok: bool = False) -> list[Segment]:
    """Blocks of ``block`` samples totalling ``fraction`` of the samples of ``trials``, apart from
    earlier blocks by at least ``guard`` samples. Refuses when the fraction cannot be held out,
    unless ``short_ok`` and the whole subject is shorter than one block (then nothing, warned)."""
    total = sum(len(prepared[i]) for i in trials)
    if fraction <= 0:
        return []
    if short_ok and total < block + 2 * guard:
        warnings.warn(f"subject {subject}: {total} samples, shorter than one {what} block ({block} samples and "
                      f"guards): all of it trains, none is held out", RuntimeWarning, stacklevel=3)
        return []
    n_blocks = max(int(round(fraction * total / block)), 1)
    blocks: list[Segment] = []
    # trials in a seeded order; a trial takes blocks while it has room (long trials may hold several)
    order = [trials[j] for j in rng.permutation(len(trials))]
    for _ in range(n_blocks):
        placed = False
        for i in order:
            n = len(prepared[i])
            if n < block + 2 * guard:
                continue
            for _ in range(50):
                start = int(rng.integers(0, n - block + 1))
                if all(start + block + guard <= a or start >= b + guard for a, b in taken.get(i, [])):
                    taken.setdefault(i, []).append((start, start + block))
                    blocks.append(Segment(i, start, start + block))
                    placed = True
                    break
            if placed:
                order = order[1:] + order[:1]  # spread blocks over trials
                break
        if not placed:
            break
    got = len(blocks) * block / max(total, 1)
    if len(blocks) < n_blocks:
        raise ConfigError(f"subject {subject}: could hold out only {got:.1%} of its {total} samples as {what} "
                          f"(asked {fraction:.0%} in {block}-sample blocks): its trials are too short or too few; "
                          f"lower the fraction or the block length (split.block_s)")
    return blocks


def _complement(prepared: list[PreparedTrial], trials: list[int], taken: dict[int, list[tuple[int, int]]],
                guard: int = 0) -> list[Segment]:
    segs = []
    for i in trials:
        pos = 0
        for a, b in sorted(taken.get(i, [])):
            if a - guard > pos:
                segs.append(Segment(i, pos, a - guard))
            pos = max(pos, b + guard)
        if pos < len(prepared[i]):
            segs.append(Segment(i, pos, len(prepared[i])))
    return segs


def _check_subjects(prepared: list[PreparedTrial], names: list[str], role: str) -> None:
    have = {p.trial.subject for p in prepared}
    missing = [s for s in names if s not in have]
    if missing:
        raise ConfigError(f"{role} subject(s) {missing} not in the dataset (has {sorted(have)})")


def make_split(prepared: list[PreparedTrial], train_subjects: list[str], test_subjects: list[str] | None = None,
               cfg: SplitConfig = SplitConfig(), name: str = "split") -> Split:
    """InDist blocks and a validation block from ``train_subjects``; CrossSub from ``test_subjects``."""
    if not train_subjects:
        raise ConfigError("the training subject list is empty: name --train-subjects, or leave it out to train "
                          "on every subject that is not a test subject")
    _check_subjects(prepared, train_subjects, "training")
    test_subjects = list(test_subjects or [])
    _check_subjects(prepared, test_subjects, "test")
    overlap = set(train_subjects) & set(test_subjects)
    if overlap:
        raise ConfigError(f"subjects {sorted(overlap)} are both training and test subjects")
    rng = np.random.default_rng(cfg.seed)
    fs = prepared[0].trial.sample_rate_hz
    block = int(round(cfg.block_s * fs))
    guard = int(round(cfg.guard_s * fs))
    taken: dict[int, list[tuple[int, int]]] = {}
    indist, val = [], []
    short_ok = cfg.short_subjects == "train"
    for subj in train_subjects:
        trials = [i for i, p in enumerate(prepared) if p.trial.subject == subj]
        indist += _carve(prepared, trials, cfg.indist_fraction, block, rng, taken, guard, "InDist test", subj,
                         short_ok)
    for subj in train_subjects:
        trials = [i for i, p in enumerate(prepared) if p.trial.subject == subj]
        val += _carve(prepared, trials, cfg.val_fraction, block, rng, taken, guard, "validation", subj, short_ok)
    train_trials = [i for i, p in enumerate(prepared) if p.trial.subject in train_subjects]
    train = _complement(prepared, train_trials, taken, guard)
    test = {"indist": indist}
    if test_subjects:
        test["crosssub"] = [Segment(i, 0, len(p)) for i, p in enumerate(prepared) if p.trial.subject in test_subjects]
    return Split(name=name, train=train, val=val, test=test, train_subjects=list(train_subjects))


def loso_splits(prepared: list[PreparedTrial], cfg: SplitConfig = SplitConfig()) -> list[Split]:
    """One split per subject: that subject is the CrossSub test set, the others train."""
    subjects = sorted({p.trial.subject for p in prepared})
    if len(subjects) < 2:
        raise ConfigError(f"leave-one-subject-out needs at least 2 subjects, got {subjects}")
    return [make_split(prepared, [s for s in subjects if s != held], [held], cfg, name=f"loso-{held}")
            for held in subjects]


def segment_record(prepared: list[PreparedTrial], segs: list[Segment]) -> list:
    """Segments as ``[trial key, start, stop]`` (JSON-able; independent of the trial list's order)."""
    return [[prepared[s.trial].trial.key, int(s.start), int(s.stop)] for s in segs]


def split_record(prepared: list[PreparedTrial], split: Split) -> dict:
    """The split's segments by trial key, saved with the model and checked at evaluation."""
    return {"train": segment_record(prepared, split.train), "val": segment_record(prepared, split.val),
            "indist": segment_record(prepared, split.test.get("indist", []))}


def check_split(prepared: list[PreparedTrial], split: Split, saved: dict | None, where: str) -> None:
    """Refuse an InDist evaluation whose rebuilt split differs from the one the model trained on."""
    if not saved:
        return
    now = split_record(prepared, split)
    for part in ("train", "val", "indist"):
        if sorted(map(tuple, now[part])) != sorted(map(tuple, saved.get(part, []))):
            raise ExotrajError(f"{where}: the {part} segments rebuilt from the split seed differ from those saved "
                               f"with the model (other data or another exotraj version?): InDist results would "
                               f"score windows the model trained on; pass --subjects to evaluate on named subjects")


def test_subjects_of(prepared: list[PreparedTrial], split: Split) -> list[str]:
    """The subjects of the split's CrossSub set, sorted."""
    return sorted({prepared[s.trial].trial.subject for s in split.test.get("crosssub", [])})
