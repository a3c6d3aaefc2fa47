"""The per-file import table and the JSON report written beside the imported dataset."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from exotraj.data.importer.convert import FileReport
from exotraj.data.importer.mapping import ImportMap
from exotraj.data.readers.open_format import write_dataset
from exotraj.data.trial import Trial
from exotraj.errors import DataError

REPORT_NAME = "import_report.json"


def _gaps(r: FileReport) -> str:
    if r.stats is None:
        return ""
    if not r.stats.gaps:
        return "0"
    return f"{len(r.stats.gaps)} (longest {max(g for _, g in r.stats.gaps):.2f} s)"


def report_table(reports: list[FileReport]) -> str:
    """A Markdown table: file, status, layout, source rate (mean: steps / span), jitter (standard
    deviation of the time steps), longest step, gaps, what was done, trials, minutes."""
    lines = ["| file | status | layout | rows | source Hz | jitter ms | max step ms | gaps | done | trials | minutes |",
             "|---|---|---|---:|---:|---:|---:|---|---|---|---:|"]
    for r in reports:
        s = r.stats
        done = r.done if r.status == "imported" else r.reason
        dropped = [f"{g['duration_s']:.2f} s" for g in r.segments if not g.get("kept")]
        if dropped:
            done += f"; dropped part(s) {', '.join(dropped)} (< one window)"
        if r.rows_dropped:
            done += f"; {r.rows_dropped} row(s) dropped (non-finite or repeated header)"
        done = done.replace("|", r"\|")  # a reason may quote a regular expression
        lines.append(
            f"| {r.file} | {r.status} | {r.layout} | {r.rows} | {f'{s.mean_rate_hz:.1f}' if s else ''} | "
            f"{f'{s.jitter_ms:.2f}' if s else ''} | {f'{s.max_step_ms:.0f}' if s else ''} | {_gaps(r)} | {done} | "
            f"{', '.join(t.split('/', 1)[1] for t in r.trials)} | {r.minutes:.2f} |")
    lines += ["", summary_line(reports)]
    errors = skipped_for_error(reports)
    if errors:
        lines += ["", "skipped for an error (fix the map or the file to import them):"]
        lines += [f"- {r.file}: {r.reason.removeprefix('error: ')}" for r in errors]
    return "\n".join(lines)


def skipped_for_error(reports: list[FileReport]) -> list[FileReport]:
    """The files skipped because they failed a check (not duplicates or too-short files)."""
    return [r for r in reports if r.skip == "error"]


def summary_line(reports: list[FileReport]) -> str:
    n_imp = sum(r.status == "imported" for r in reports)
    n_dup = sum(r.skip == "duplicate" for r in reports)
    n_short = sum(r.skip == "too short" for r in reports)
    n_err = len(skipped_for_error(reports))
    minutes = sum(r.minutes for r in reports)
    return (f"{len(reports)} file(s): {n_imp} imported ({sum(len(r.trials) for r in reports)} trial(s), "
            f"{minutes:.2f} min), {n_dup} duplicate(s) skipped, {n_short} too short skipped, "
            f"{n_err} skipped for an error")


def _clear(out: Path) -> None:
    """Remove what an earlier import wrote: subject folders of trial files and the report."""
    for sub in out.iterdir():
        if sub.is_dir() and all(p.suffix in (".parquet", ".csv", ".json") for p in sub.iterdir()):
            shutil.rmtree(sub)
    (out / REPORT_NAME).unlink(missing_ok=True)


def write_import(trials: list[Trial], reports: list[FileReport], imap: ImportMap, source: Path, out: Path,
                 fmt: str = "parquet", overwrite: bool = False) -> list[Path]:
    """Write the trials in the open format under ``out`` plus ``out/import_report.json``; each
    trial's sidecar gets its file's ``recorded`` object (:attr:`FileReport.recorded`)."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise DataError(f"{out}: output folder is not empty; choose a new folder or pass --overwrite "
                            "(which deletes the trials and report of an earlier import there)")
        _clear(out)
        if any(out.iterdir()):
            raise DataError(f"{out}: holds files that are not an earlier import's; not overwriting")
    out.mkdir(parents=True, exist_ok=True)
    recorded = {key: r.recorded for r in reports if r.recorded is not None for key in r.trials}
    paths = write_dataset(trials, out, fmt, recorded)
    (out / REPORT_NAME).write_text(json.dumps({
        "map": imap.path, "map_name": imap.name, "source": str(source),
        "target_rate_hz": imap.resample.target_rate_hz, "max_gap_s": imap.resample.max_gap_s,
        "min_duration_s": imap.resample.min_duration_s, "interpolant": imap.resample.interpolant,
        "files": [r.to_dict() for r in reports],
    }, indent=2, allow_nan=False) + "\n")  # strict JSON: readable by any parser
    return paths
