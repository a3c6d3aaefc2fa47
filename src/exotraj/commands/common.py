"""Options and helpers shared by the command groups."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from exotraj.data.readers import load_dataset, reader_names
from exotraj.data.trial import Trial


def subject_list(text: str | None) -> list[str] | None:
    if not text:
        return None
    return [s.strip() for s in text.split(",") if s.strip()]


def add_dataset_args(p: argparse.ArgumentParser, subjects: bool = True, default: str = "synthetic") -> None:
    p.add_argument("--dataset", default=default, choices=reader_names(),
                   help=f"dataset reader (default {default}; synthetic needs no --root)")
    p.add_argument("--root", default=None, help="dataset folder, e.g. ../shared/datasets/hipexo-kang")
    if subjects:
        p.add_argument("--subjects", default=None, help="comma-separated subject ids (default: all)")


def load_from_args(args: argparse.Namespace, subjects: list[str] | None = None) -> list[Trial]:
    return load_dataset(args.dataset, args.root, subjects if subjects is not None else subject_list(getattr(args, "subjects", None)))


def write_json(obj: object, path: str | Path | None) -> None:
    """Write ``obj`` as JSON to ``path`` ('-' or None: standard output)."""
    text = json.dumps(obj, indent=2, default=float)
    if path in (None, "-"):
        print(text)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")


def bench_subparsers(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The sub-commands of ``exotraj bench`` in THIS parser (created on first use), so each
    command group adds its own benchmark (``bench mpc``, ``bench predictor``)."""
    bench = sub.choices.get("bench")
    if bench is None:
        bench = sub.add_parser("bench", help="benchmarks: mpc, predictor")
        bench.set_defaults(func=lambda a: (bench.print_help(), 2)[1])
        return bench.add_subparsers(dest="bench_command", metavar="BENCH_COMMAND")
    return next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
