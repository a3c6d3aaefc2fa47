"""``exotraj data summary``, ``exotraj data convert`` and ``exotraj data import``."""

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
    i = dsub.add_parser("import", help="import another device's logs with a TOML map (docs/import.md)")
    i.add_argument("--from", dest="source", required=True, help="folder of the device's CSV/Parquet logs")
    i.add_argument("--map", required=True, help="import map (TOML), e.g. maps/tmech-hipexo.toml")
    i.add_argument("--out", required=True, help="output dataset folder (open format; read it with --dataset exotraj)")
    i.add_argument("--format", default="parquet", choices=["parquet", "csv"])
    i.add_argument("--overwrite", action="store_true", help="replace an earlier import in --out")
    i.add_argument("--json", default=None, help="also write the per-file report as JSON to this path ('-': stdout)")
    i.set_defaults(func=cmd_import)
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


def cmd_import(args: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from exotraj.commands.common import write_json
    from exotraj.data.importer import import_folder, load_map, report_table, write_import

    imap = load_map(args.map)
    trials, reports = import_folder(Path(args.source), imap, progress=lambda files: tqdm(
        files, desc="import", unit="file", file=sys.stderr, disable=not sys.stderr.isatty()))
    write_import(trials, reports, imap, Path(args.source), Path(args.out), args.format, args.overwrite)
    print(report_table(reports))
    print(f"wrote {len(trials)} trials to {args.out} ({args.format} + JSON sidecars, report in "
          f"{Path(args.out) / 'import_report.json'}); read with --dataset exotraj --root {args.out}")
    if args.json:
        write_json({"files": [r.to_dict() for r in reports]}, args.json)
    return 0
