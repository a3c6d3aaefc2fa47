"""``exotraj data summary`` and ``exotraj data convert``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from exotraj.commands.common import add_dataset_args, load_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="inspect and convert datasets")
    dsub = p.add_subparsers(dest="data_command", metavar="DATA_COMMAND")
    s = dsub.add_parser("summary", help="subjects, trials, minutes, activity shares, channel ranges")
    add_dataset_args(s)
    s.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    s.set_defaults(func=cmd_summary)
    c = dsub.add_parser("convert", help="convert a dataset to the open exotraj format (Parquet + JSON sidecars)")
    add_dataset_args(c)
    c.add_argument("--out", required=True, help="output dataset folder")
    c.add_argument("--format", default="parquet", choices=["parquet", "csv"])
    c.set_defaults(func=cmd_convert)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def cmd_summary(args: argparse.Namespace) -> int:
    from exotraj.data.summary import summarize, summary_markdown

    s = summarize(load_from_args(args))
    print(json.dumps(s, indent=2) if args.json else summary_markdown(s))
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from exotraj.data.readers.open_format import write_dataset

    trials = load_from_args(args)
    write_dataset(trials, Path(args.out), args.format)
    print(f"wrote {len(trials)} trials to {args.out} ({args.format} + JSON sidecars)")
    return 0
