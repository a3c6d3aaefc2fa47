"""A folder of device logs -> canonical trials at the model's rate, with a report per file.

Per file: read it and pick its layout (:mod:`.layouts`), convert each mapped column to its
canonical channel (:mod:`.mapping`, :mod:`.units`), check the time stamps, split at gaps and
resample (:mod:`.resample`), label subject/trial/condition/activity, read when it was recorded
from the file name's ``date``/``clock`` groups (:mod:`.recorded`), and drop segments
shorter than one model window (T_o + T_p samples of :class:`~exotraj.timing.Timing`); a file
whose time stamps span less than the map's ``min_duration_s`` is too short as a whole.

``import_file`` raises on any problem, naming the file. ``import_folder`` never stops at one
file: it reports and skips files whose bytes duplicate an earlier file (``skip = "duplicate"``),
files too short to give one window (``"too short"``; both are normal in a device's logs) and
files that fail a check (``"error"``: the path does not match ``meta.pattern``, no layout fits,
a mapped column is absent or not numeric, time goes backwards, ...), each with its reason. It
fails only when the map itself is at fault (two files give one trial name), when no file is
included, or when no trial at all is imported.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from exotraj.data.channels import ACTIVITIES, ACTIVITY_CODE
from exotraj.data.importer.layouts import (Table, find_files, label_column, numeric_column, path_fields,
                                           read_table, rel_path)
from exotraj.data.importer.mapping import FieldRule, ImportMap
from exotraj.data.importer.recorded import recorded_from_fields
from exotraj.data.importer.resample import Segment, TimeStats, check_time, describe, resample, time_stats
from exotraj.data.readers.checks import fill_short_nan_gaps
from exotraj.data.trial import Trial
from exotraj.errors import DataError
from exotraj.timing import Timing


class TrialTooShort(DataError):
    """A file or trial gives less than one model window (or the map's minimum) after resampling.

    ``report``: what was learnt about the file before (rows, sampling), when anything was.
    """

    def __init__(self, message: str, report: "FileReport | None" = None) -> None:
        super().__init__(message)
        self.report = report


@dataclass
class FileReport:
    """What the import did with one file (the per-trial table of ``exotraj data import``)."""

    file: str
    status: str  # "imported" or "skipped"
    reason: str = ""
    skip: str = ""  # why skipped: "duplicate", "too short" (normal skips) or "error" (failed a check)
    layout: str = ""
    rows: int = 0
    rows_dropped: int = 0  # non-finite values or repeated header rows
    stats: TimeStats | None = None
    done: str = ""
    segments: list[dict] = field(default_factory=list)
    trials: list[str] = field(default_factory=list)
    minutes: float = 0.0
    recorded: dict | None = None  # the sidecar's "recorded" object of every trial of the file

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("file", "status", "reason", "skip", "layout", "rows", "rows_dropped",
                                            "done", "segments", "trials", "minutes", "recorded")}
        d["time"] = self.stats.to_dict() if self.stats else None
        return d


def window_samples(timing: Timing) -> int:
    """One model window: T_o + T_p steps."""
    return timing.obs_steps + timing.pred_steps


def _field(rule: FieldRule, name: str, fields: dict[str, str], table: Table, where: str) -> str:
    if rule.template is not None:
        value = rule.template.format(**fields)
    else:
        labels = label_column(table.frame, rule.column)
        values = sorted(set(labels.tolist()))
        if len(values) != 1:
            raise DataError(f"{where}: column {rule.column!r} gives the {name} and must hold one value per file; "
                            f"it has {len(values)}: {values[:5]}")
        value = values[0]
    return rule.values.get(value, value)


def _activity(rule: FieldRule, fields: dict[str, str], table: Table, where: str, rows: np.ndarray) -> np.ndarray:
    """Activity code per source row."""
    if rule.template is not None:
        raw = rule.template.format(**fields)
        label = rule.values.get(raw, raw)
        if label not in ACTIVITY_CODE:
            raise DataError(f"{where}: activity {raw!r}" + (f" (mapped to {label!r})" if label != raw else "")
                            + f" is not a known label {list(ACTIVITIES)}; map it with meta.values.activity")
        return np.full(len(rows), ACTIVITY_CODE[label], dtype=np.int8)
    labels = label_column(table.frame, rule.column)[rows]
    mapped = np.array([rule.values.get(s, s) for s in labels], dtype=object)
    bad = sorted({s for s, m in zip(labels, mapped) if m not in ACTIVITY_CODE})
    if bad:
        raise DataError(f"{where}: column {rule.column!r} has activity value(s) {bad[:5]} that map to no known "
                        f"label {list(ACTIVITIES)}; map them with meta.activity.values")
    return np.array([ACTIVITY_CODE[m] for m in mapped], dtype=np.int8)


def _first_present(columns: tuple[str, ...], have: Iterable[str]) -> str:
    have = set(have)
    return next(c for c in columns if c in have)


def import_file(path: Path, root: Path, imap: ImportMap, timing: Timing | None = None) -> tuple[list[Trial], FileReport]:
    """Import one log file: its trials (one per kept segment) and its report.

    Raises :class:`TrialTooShort` when nothing of at least one window remains.
    """
    timing = timing or Timing()
    path, root = Path(path), Path(root)
    where = str(path)
    rel = rel_path(path, root)
    rs = imap.resample
    fields = path_fields(path, root, imap.meta, imap.path)
    table = read_table(path, root, imap)
    lay = table.layout
    report = FileReport(file=rel, status="imported", layout=lay.name, rows=len(table.frame),
                        rows_dropped=table.header_rows_dropped)
    need = window_samples(timing)
    window_s = need / rs.target_rate_hz
    if len(table.frame) < 2:
        raise TrialTooShort(f"{where}: only {len(table.frame)} data row(s)"
                            + (f" ({table.header_rows_dropped} repeated header row(s) dropped)"
                               if table.header_rows_dropped else "")
                            + f"; a trial needs at least {need} samples ({window_s:g} s) at {rs.target_rate_hz:g} Hz",
                            report)

    # Source columns -> canonical channels (SI), in map order.
    names = [c.channel for c in lay.channels]
    used = {}
    x = np.empty((len(table.frame), len(names)))
    for j, ch in enumerate(lay.channels):
        col = _first_present(ch.columns, table.frame.columns)
        used[ch.channel] = col
        x[:, j] = ch.convert(numeric_column(table.frame, col, where))

    if lay.time.column:
        t = numeric_column(table.frame, lay.time.column, where) * lay.time.unit.factor
        ok = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
        report.rows_dropped += int((~ok).sum())
        rows = np.flatnonzero(ok)
        t, x = t[rows], x[rows]
        if len(t) < 2:
            raise TrialTooShort(f"{where}: only {len(t)} row(s) with finite time and channel values", report)
        check_time(t, where, lay.time.column, rows)
    else:
        ok = np.all(np.isfinite(x), axis=1)
        if not ok.any():
            raise DataError(f"{where}: no row has all mapped columns finite")
        first, last = int(np.argmax(ok)), len(ok) - int(np.argmax(ok[::-1]))
        report.rows_dropped += len(ok) - (last - first)
        rows = np.arange(first, last)
        x = np.stack([fill_short_nan_gaps(x[first:last, j], where, used[n]) for j, n in enumerate(names)], axis=1)
        t = (rows - first) / lay.time.rate_hz
    stats = time_stats(t, rs.max_gap_s)
    report.stats = stats
    if stats.span_s < rs.min_duration_s:
        raise TrialTooShort(f"{where}: {stats.span_s:.2f} s recorded, below the map's min_duration_s = "
                            f"{rs.min_duration_s:g} s", report)

    activity_rows = _activity(imap.meta.activity, fields, table, where, rows)
    subject = _field(imap.meta.subject, "subject", fields, table, where)
    trial_name = _field(imap.meta.trial, "trial", fields, table, where)
    condition = _field(imap.meta.condition, "condition", fields, table, where)
    recorded, no_start = recorded_from_fields(fields)

    if lay.time.rate_hz is not None and lay.time.rate_hz == rs.target_rate_hz:
        # Uniform rows already at the target rate: kept exactly as recorded.
        segments = [Segment(t, x, np.arange(len(t)))]
        report.done = f"kept as recorded (uniform rows at {rs.target_rate_hz:g} Hz)"
    else:
        segments = resample(t, x, rs.target_rate_hz, rs.max_gap_s, rs.interpolant)
        report.done = describe(stats.mean_rate_hz, rs.target_rate_hz, rs.interpolant)
    if stats.gaps:
        report.done += f"; split at {len(stats.gaps)} gap(s) > {rs.max_gap_s:g} s"
    report.recorded = recorded
    if no_start:
        # Said here because the recording order of this subject falls back without it.
        report.done += f"; recording start unknown ({no_start})"

    trials: list[Trial] = []
    for k, seg in enumerate(segments, start=1):
        n = len(seg.t)
        start = float(seg.t[0] - t[0]) if n else None  # None: no grid sample (JSON has no NaN)
        info = {"segment": k, "start_s": start, "duration_s": n / rs.target_rate_hz, "samples": n}
        if n < need:
            info["kept"] = False
            info["why"] = f"shorter than {window_s:g} s"
            report.segments.append(info)
            continue
        name = trial_name if len(segments) == 1 else f"{trial_name}_seg{k}"
        channels = {c: seg.values[:, j].copy() for j, c in enumerate(names)}
        span = f"{start:.2f}-{start + n / rs.target_rate_hz:.2f} s"
        trials.append(Trial(subject=subject, name=name, sample_rate_hz=rs.target_rate_hz, channels=channels,
                            activity=activity_rows[seg.source_index], condition=condition,
                            source=f"{rel} [{span}] via {Path(imap.path).name}"))
        info["kept"] = True
        info["trial"] = f"{subject}/{name}"
        report.segments.append(info)
    if not trials:
        parts = ", ".join(f"{s['duration_s']:.2f} s" for s in report.segments)
        raise TrialTooShort(f"{where}: {stats.span_s:.2f} s recorded; after resampling to {rs.target_rate_hz:g} Hz "
                            f"and splitting at gaps > {rs.max_gap_s:g} s the part(s) last {parts}, each shorter "
                            f"than one window of {need} samples ({window_s:g} s, T_o + T_p)", report)
    report.trials = [t.key for t in trials]
    report.minutes = sum(t.duration_s for t in trials) / 60
    return trials, report


def _without_path(e: Exception, path: Path) -> str:
    """The message without its leading ``PATH: `` (the table names the file)."""
    text = str(e)
    return text[len(str(path)) + 2:] if text.startswith(f"{path}: ") else text


def import_folder(root: str | Path, imap: ImportMap, timing: Timing | None = None,
                  progress: Callable[[Iterable[Path]], Iterable[Path]] | None = None
                  ) -> tuple[list[Trial], list[FileReport]]:
    """Import every file of ``root`` the map includes; a file that is a duplicate, too short or fails a
    check is reported with its reason and skipped (``FileReport.skip``), the rest is imported."""
    root = Path(root)
    files = find_files(root, imap)
    seen: dict[str, str] = {}
    trials: list[Trial] = []
    reports: list[FileReport] = []
    keys: dict[str, str] = {}
    for path in (progress(files) if progress else files):
        rel = rel_path(path, root)
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as e:
            reports.append(FileReport(file=rel, status="skipped", skip="error", reason=f"error: cannot read ({e})"))
            continue
        if digest in seen:
            reports.append(FileReport(file=rel, status="skipped", skip="duplicate",
                                      reason=f"duplicate of {seen[digest]} (same bytes)"))
            continue
        seen[digest] = rel
        try:
            got, rep = import_file(path, root, imap, timing)
        except TrialTooShort as e:
            rep = e.report or FileReport(file=rel, status="skipped")
            rep.status, rep.skip, rep.reason = "skipped", "too short", f"too short: {_without_path(e, path)}"
            rep.segments, rep.done = [], ""
            reports.append(rep)
            continue
        except DataError as e:
            reports.append(FileReport(file=rel, status="skipped", skip="error",
                                      reason=f"error: {_without_path(e, path)}"))
            continue
        for t in got:
            if t.key in keys:
                raise DataError(f"{path}: gives trial {t.key!r}, which {keys[t.key]} gave too; make meta.trial "
                                f"unique (e.g. include {{stem}}) in {imap.path}")
            keys[t.key] = rel
        trials.extend(got)
        reports.append(rep)
    if not trials:
        why = "; ".join(f"{r.file}: {r.reason}" for r in reports[:5])
        raise DataError(f"{root}: no trial imported from {len(files)} file(s) ({why})")
    return trials, reports
