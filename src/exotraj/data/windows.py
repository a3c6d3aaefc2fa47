"""Lazy observation/target windows over prepared trials.

A window ending at sample ``t`` of a trial has observation ``features[t - T_o + 1 : t + 1]``
(shape [T_o, F]) and target ``targets[t + 1 : t + 1 + T_p]`` (shape [T_p, 4]): the target
starts the step after the last observation. Windows are an index map ``(trial, t)`` over
strided views: nothing is copied until a batch is gathered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from exotraj.data.preprocess import PreparedTrial
from exotraj.errors import ConfigError
from exotraj.timing import Timing


@dataclass(frozen=True)
class Segment:
    """Samples ``[start, stop)`` of trial ``trial``; windows lie wholly inside one segment."""

    trial: int
    start: int
    stop: int


def window_ends(seg: Segment, obs_steps: int, pred_steps: int, stride: int) -> np.ndarray:
    """Last-observation indices of every window inside ``seg``."""
    first = seg.start + obs_steps - 1
    last = seg.stop - pred_steps - 1
    if last < first:
        return np.empty(0, dtype=np.int64)
    return np.arange(first, last + 1, stride, dtype=np.int64)


class WindowSet:
    """Windows of a list of prepared trials restricted to ``segments``."""

    def __init__(self, prepared: list[PreparedTrial], segments: list[Segment], timing: Timing, stride: int = 1):
        if stride < 1:
            raise ConfigError(f"window stride must be >= 1, got {stride}")
        self.prepared = prepared
        self.segments = list(segments)
        self.timing = timing
        self.stride = stride
        T_o, T_p = timing.obs_steps, timing.pred_steps
        parts = []
        for seg in self.segments:
            ends = window_ends(seg, T_o, T_p, stride)
            parts.append(np.stack([np.full_like(ends, seg.trial), ends], axis=1))
        self.index = np.concatenate(parts, axis=0) if parts else np.empty((0, 2), dtype=np.int64)
        # Strided views: [n_windows, F, T_o] without copying.
        self._obs_views = {i: sliding_window_view(prepared[i].features, T_o, axis=0)
                           for i in {s.trial for s in self.segments} if len(prepared[i]) >= T_o}
        self._tgt_views = {i: sliding_window_view(prepared[i].targets, T_p, axis=0)
                           for i in {s.trial for s in self.segments} if len(prepared[i]) >= T_p}

    def __len__(self) -> int:
        return len(self.index)

    @property
    def n_features(self) -> int:
        return self.prepared[0].features.shape[1]

    def gather(self, rows: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Observation [B, T_o, F] float32 and target [B, T_p, 4] float32 of the given windows."""
        rows = np.asarray(rows, dtype=np.int64)
        T_o = self.timing.obs_steps
        obs = np.empty((len(rows), T_o, self.n_features), dtype=np.float32)
        tgt = np.empty((len(rows), self.timing.pred_steps, 4), dtype=np.float32)
        idx = self.index[rows]
        for trial in np.unique(idx[:, 0]):
            m = idx[:, 0] == trial
            ends = idx[m, 1]
            obs[m] = self._obs_views[trial][ends - T_o + 1].transpose(0, 2, 1)
            tgt[m] = self._tgt_views[trial][ends + 1].transpose(0, 2, 1)
        return obs, tgt

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        o, t = self.gather([i])
        return o[0], t[0]

    def subjects(self) -> list[str]:
        return sorted({self.prepared[s.trial].trial.subject for s in self.segments})

    def activity_at_end(self) -> np.ndarray:
        """Activity code at the last observed sample of each window."""
        out = np.empty(len(self.index), dtype=np.int8)
        for trial in np.unique(self.index[:, 0]):
            m = self.index[:, 0] == trial
            out[m] = self.prepared[trial].activity[self.index[m, 1]]
        return out
