"""Replay of recorded trials as a device (``--device replay:PATH``).

``PATH`` is a file or a folder in a format the readers know: ``.npy`` / ``.npy.gz`` files are
hipexo-kang logs (:func:`exotraj.data.readers.hipexo_kang.read_file`); a folder of them (a
subject folder ``ABxx``) is read file by file; a dataset folder goes to
:func:`exotraj.data.readers.load_dataset`, with ``dataset`` naming the reader where the path
cannot tell. The trials play one after another, one sample per ``read()`` (each trial a new
session), looping when ``loop`` is set. Commanded torque is recorded (``torques``).

Fault injection for tests: :class:`ReplayFault` ``nan`` (channel value NaN), ``stale`` (no new
sample), ``jump`` (a step added to a channel), each from read ``tick`` for ``ticks`` reads
(None: to the end).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exotraj.data.channels import HIP_ANGLE
from exotraj.data.trial import Trial
from exotraj.errors import DataError, ExotrajError
from exotraj.runtime.devices.base import SensorFrame


@dataclass(frozen=True)
class ReplayFault:
    kind: str  # "nan" | "stale" | "jump"
    tick: int
    ticks: int | None = 1
    channel: str = HIP_ANGLE["l"]
    value: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("nan", "stale", "jump"):
            raise ExotrajError(f"replay fault kind must be nan, stale or jump, got {self.kind!r}")

    def active(self, k: int) -> bool:
        return k >= self.tick and (self.ticks is None or k < self.tick + self.ticks)


def _guess_reader(path: Path) -> str | None:
    from exotraj.data.readers.hipexo_kang import _SUBJECT_RE

    if (path / "data").is_dir() or any(p.is_dir() and _SUBJECT_RE.match(p.name) for p in path.iterdir()):
        return "hipexo-kang"
    return None


def _kang_files(p: Path) -> list[tuple[Path, str | None]]:
    from exotraj.data.readers.hipexo_kang import _SUBJECT_RE, _data_dir

    data = _data_dir(p)
    out = []
    for subj in sorted(d for d in data.iterdir() if d.is_dir() and _SUBJECT_RE.match(d.name)):
        seen = set()
        for f in sorted(subj.iterdir()):
            stem = f.name.removesuffix(".gz")
            if f.name.endswith((".npy", ".npy.gz")) and stem not in seen:
                seen.add(stem)
                out.append((f, subj.name))
    return out


def load_trials(path: str | Path, dataset: str | None = None, max_duration_s: float | None = None) -> list[Trial]:
    """The trials a ``replay:PATH`` names (see the module doc).

    ``max_duration_s``: a hipexo-kang folder is read only until this much recording is loaded
    (a replay loops anyway), so a short run on the whole dataset starts quickly.
    """
    from exotraj.data.readers import get_reader, load_dataset
    from exotraj.data.readers.hipexo_kang import read_file

    if str(path) in ("synthetic",) and dataset in (None, "synthetic"):
        return load_dataset("synthetic", None)
    p = Path(path)
    if not p.exists():
        raise DataError(f"replay:{path}: no such file or folder")
    name = p.name
    if p.is_file():
        if name.endswith((".npy", ".npy.gz")) and dataset in (None, "hipexo-kang"):
            return [read_file(p)]
        if dataset is None and name.endswith((".parquet", ".csv")) and p.with_suffix(".json").is_file():
            dataset = "exotraj"  # an open-format trial: the table and its sidecar
        if dataset is None:
            raise DataError(f"replay:{path}: cannot tell the format from the file name; give --dataset NAME")
        import importlib

        get_reader(dataset)
        from exotraj.data.readers import _READER_MODULES

        mod = importlib.import_module(_READER_MODULES[dataset])
        read_one = getattr(mod, "read_file", None) or getattr(mod, "read_trial", None)
        if read_one is None:
            raise DataError(f"replay:{path}: reader {dataset!r} reads folders only; give the dataset folder")
        out = read_one(p)
        return list(out) if isinstance(out, (list, tuple)) else [out]
    # a folder
    files = sorted(f for f in p.iterdir() if f.is_file() and f.name.endswith((".npy", ".npy.gz")))
    if files and dataset in (None, "hipexo-kang"):
        seen, trials = set(), []
        for f in files:
            stem = f.name.removesuffix(".gz")
            if stem not in seen:
                seen.add(stem)
                trials.append(read_file(f))
        return trials
    dataset = dataset or _guess_reader(p)
    if dataset == "hipexo-kang" and max_duration_s is not None:
        trials, total = [], 0.0
        for f, subj in _kang_files(p):
            trials.append(read_file(f, subj))
            total += trials[-1].duration_s
            if total >= max_duration_s:
                break
        if trials:
            return trials
    if dataset is None:
        raise DataError(f"replay:{path}: cannot tell the dataset format of this folder; give --dataset NAME")
    return load_dataset(dataset, p)


class ReplayDevice:
    """Plays trials sample by sample; ``write`` records the torque of each tick."""

    def __init__(self, trials: list[Trial], *, loop: bool = True, channels: list[str] | None = None,
                 faults: list[ReplayFault] | None = None, source: str = "") -> None:
        if not trials:
            raise DataError(f"replay:{source}: no trials")
        common = [c for c in trials[0].channels if all(c in t.channels for t in trials)]
        names = tuple(channels) if channels is not None else tuple(common)
        missing = [c for c in names if c not in common]
        if missing:
            raise DataError(f"replay:{source}: channel(s) {missing} missing from some trials")
        rates = {t.sample_rate_hz for t in trials}
        if len(rates) != 1:
            raise DataError(f"replay:{source}: trials have different sample rates {sorted(rates)}")
        self.sample_rate_hz = rates.pop()
        self.channel_names = names
        self.trials = trials
        self.source = source
        self.loop = loop
        self.data = np.ascontiguousarray(np.concatenate([t.matrix(names) for t in trials], axis=0))
        self.trial_of = np.concatenate([np.full(len(t), i, dtype=np.int32) for i, t in enumerate(trials)])
        self.activity = np.concatenate([t.activity for t in trials]).astype(np.int32)
        self.n = len(self.data)
        self.faults = list(faults or [])
        self._scratch = np.empty(len(names))
        self._reads = 0
        self._pos = 0
        self._pass = 0
        self._seq = 0
        self._frame = SensorFrame(0, 0.0, self._scratch, names)
        self._torque_chunks: list[np.ndarray] = [np.zeros((4096, 2))]
        self._nt = 0
        self._finished = False

    @classmethod
    def from_path(cls, path: str, *, dataset: str | None = None, loop: bool = True,
                  max_duration_s: float | None = None, **kw) -> "ReplayDevice":
        return cls(load_trials(path, dataset, max_duration_s), loop=loop, source=str(path), **kw)

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def duration_s(self) -> float:
        return self.n / self.sample_rate_hz

    def read(self) -> SensorFrame | None:
        k = self._reads
        self._reads += 1
        if self._finished:
            return None
        pos = self._pos
        values = self.data[pos]
        self._pos += 1
        if self._pos >= self.n:  # time passes even when a sample is lost (stale)
            if self.loop:
                self._pos = 0
                self._pass += 1
            else:
                self._finished = True
        fr = self._frame
        fr.session = (self._pass - (1 if self._pos == 0 and self.loop else 0)) * len(self.trials) + int(self.trial_of[pos])
        if self.faults:
            for f in self.faults:
                if f.active(k):
                    if f.kind == "stale":
                        return None
                    if values is not self._scratch:
                        self._scratch[:] = values
                        values = self._scratch
                    j = self.channel_names.index(f.channel)
                    if f.kind == "nan":
                        values[j] = np.nan
                    else:
                        values[j] += f.value
        fr.values = values
        fr.seq = self._seq
        fr.timestamp = self._seq / self.sample_rate_hz
        fr.activity = int(self.activity[pos])
        self._seq += 1
        return fr

    def write(self, torque: np.ndarray) -> None:
        c = self._torque_chunks[-1]
        i = self._nt % len(c)
        if i == 0 and self._nt:
            c = np.zeros((4096, 2))
            self._torque_chunks.append(c)
        c[i, 0] = torque[0]
        c[i, 1] = torque[1]
        self._nt += 1

    @property
    def torques(self) -> np.ndarray:
        """Every commanded torque so far, [ticks, 2] (N m)."""
        return np.concatenate(self._torque_chunks, axis=0)[: self._nt]

    def stats(self) -> dict:
        return {"kind": "replay", "source": self.source, "trials": len(self.trials),
                "recorded_s": round(self.duration_s, 3), "reads": self._reads, "passes": self._pass}
