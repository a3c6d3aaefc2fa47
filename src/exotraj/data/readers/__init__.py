"""Dataset readers: one registry, one call.

A dataset is a folder; ``load_dataset(name, root, subjects)`` returns its trials. Readers
register with :func:`register_reader`; each checks what it reads and raises
:class:`~exotraj.errors.DataError` naming the file and the problem.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable, Protocol

from exotraj.data.trial import Trial
from exotraj.errors import DataError


class Reader(Protocol):
    def __call__(self, root: Path | None, subjects: list[str] | None) -> list[Trial]: ...


READERS: dict[str, Reader] = {}
_READER_MODULES = {
    "hipexo-kang": "exotraj.data.readers.hipexo_kang",
    "trq-estimation": "exotraj.data.readers.trq_estimation",
    "exotraj": "exotraj.data.readers.open_format",
    "synthetic": "exotraj.data.readers.synthetic",
}
NEEDS_ROOT = {"hipexo-kang", "trq-estimation", "exotraj"}


def register_reader(name: str) -> Callable[[Reader], Reader]:
    def deco(fn: Reader) -> Reader:
        READERS[name] = fn
        return fn

    return deco


def reader_names() -> list[str]:
    return sorted(_READER_MODULES)


def get_reader(name: str) -> Reader:
    if name not in _READER_MODULES:
        raise DataError(f"unknown dataset reader {name!r}; known: {', '.join(reader_names())}")
    if name not in READERS:
        importlib.import_module(_READER_MODULES[name])
    return READERS[name]


def load_dataset(name: str, root: str | Path | None = None, subjects: list[str] | None = None) -> list[Trial]:
    """Read every trial of dataset ``name`` under ``root`` (optionally only ``subjects``)."""
    reader = get_reader(name)
    if name in NEEDS_ROOT:
        if root is None:
            raise DataError(f"dataset {name!r} needs --root DIR (the folder that holds its files)")
        root = Path(root)
        if not root.exists():
            raise DataError(f"{root}: dataset folder does not exist")
    trials = reader(Path(root) if root is not None else None, subjects)
    if not trials:
        raise DataError(f"{root}: no trials found for dataset {name!r}")
    if subjects:
        found = {t.subject for t in trials}
        missing = [s for s in subjects if s not in found]
        if missing:
            raise DataError(f"{root}: unknown subject(s) {missing}; this dataset has {sorted(found)}")
    return trials


def check_subjects(requested: list[str] | None, available: list[str], where: str) -> None:
    """Raise a clear error for requested subjects that the dataset lacks."""
    if requested:
        missing = [s for s in requested if s not in available]
        if missing:
            raise DataError(f"{where}: unknown subject(s) {missing}; available: {sorted(available)}")
