"""``exotraj demo``: the main job on the built-in synthetic default (see README)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the whole chain on the built-in synthetic gait (no real data needed)")
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--fresh", action="store_true", help="retrain even if the demo trained a model before")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from exotraj.evaluation.demo import run_demo

    run_demo(Path(args.out), fresh=args.fresh)
    return 0
