"""Subject-wise splits (SPEC section 3): InDist, CrossSub, leave-one-subject-out.

- InDist: 5 % of each training subject's samples held out as contiguous blocks (several
  seconds each, in seeded trials at seeded positions); training windows come from what is
  left on either side, so no window straddles a block boundary and no sample is shared.
- A validation block for early stopping is held out the same way from the training part.
- CrossSub: all windows of subjects never seen in training.
- LOSO: one fold per subject.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from exotraj.data.preprocess import PreparedTrial
from exotraj.data.windows import Segment
from exotraj.errors import ConfigError


@dataclass(frozen=True)
class SplitConfig:
    indist_fraction: float = 0.05
    val_fraction: float = 0.05
    block_s: float = 6.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("indist_fraction", "val_fraction"):
            v = getattr(self, name)
            if not 0 <= v < 0.5:
                raise ConfigError(f"split.{name} must be in [0, 0.5), got {v}")
        if self.block_s <= 0:
            raise ConfigError(f"split.block_s must be > 0 s, got {self.block_s}")


@dataclass
class Split:
    """Segments of the prepared trial list for training, validation and the test sets."""

    name: str
    train: list[Segment]
    val: list[Segment]
    test: dict[str, list[Segment]] = field(default_factory=dict)
    train_subjects: list[str] = field(default_factory=list)


def _carve(prepared: list[PreparedTrial], trials: list[int], fraction: float, block: int,
           rng: np.random.Generator, taken: dict[int, list[tuple[int, int]]]) -> list[Segment]:
    """Pick blocks totalling ``fraction`` of the samples of ``trials`` (one per trial, avoiding taken)."""
    total = sum(len(prepared[i]) for i in trials)
    n_blocks = int(round(fraction * total / block)) if fraction > 0 else 0
    if fraction > 0:
        n_blocks = max(n_blocks, 1)
    free = [i for i in trials if len(prepared[i]) >= 2 * block and not taken.get(i)]
    if n_blocks > len(free):
        free = [i for i in trials if len(prepared[i]) >= 3 * block]
    order = rng.permutation(len(free))
    blocks = []
    for j in order[:n_blocks]:
        i = free[j]
        n = len(prepared[i])
        for _ in range(50):
            start = int(rng.integers(0, n - block + 1))
            if all(start + block <= a or start >= b for a, b in taken.get(i, [])):
                break
        else:
            continue
        taken.setdefault(i, []).append((start, start + block))
        blocks.append(Segment(i, start, start + block))
    return blocks


def _complement(prepared: list[PreparedTrial], trials: list[int], taken: dict[int, list[tuple[int, int]]]) -> list[Segment]:
    segs = []
    for i in trials:
        pos = 0
        for a, b in sorted(taken.get(i, [])):
            if a > pos:
                segs.append(Segment(i, pos, a))
            pos = max(pos, b)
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
    taken: dict[int, list[tuple[int, int]]] = {}
    indist, val = [], []
    for subj in train_subjects:
        trials = [i for i, p in enumerate(prepared) if p.trial.subject == subj]
        indist += _carve(prepared, trials, cfg.indist_fraction, block, rng, taken)
    for subj in train_subjects:
        trials = [i for i, p in enumerate(prepared) if p.trial.subject == subj]
        val += _carve(prepared, trials, cfg.val_fraction, block, rng, taken)
    train_trials = [i for i, p in enumerate(prepared) if p.trial.subject in train_subjects]
    train = _complement(prepared, train_trials, taken)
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
