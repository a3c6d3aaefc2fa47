"""The import map: how another device's log files become canonical trials (a TOML file).

Format (``docs/import.md`` has a worked example)::

    format = "exotraj-import-map"
    version = 1
    name = "my-device"

    [files]                      # which files under --from are logs (globs on the relative path)
    include = ["**/*.csv"]
    exclude = []

    [resample]
    target_rate_hz = 200.0       # default: the pipeline's rate, 1 / Timing.dt
    max_gap_s = 0.1              # a longer gap between time stamps splits the trial
    min_duration_s = 0.0         # files spanning less are skipped (parts < one window always are)
    interpolant = "cubic"        # or "pchip" (no overshoot when stamps jitter more than sampling)

    [meta]                       # subject, trial, condition, activity of each file
    pattern = '(?P<subject>[^/]+)/(?P<task>\\w+)_\\d+\\.csv'   # regex, full match on the path
    subject = "{subject}"        # templates over the pattern's groups and {stem} {name} {parent}
    trial = "{stem}"
    condition = ""
    activity = "{task}"          # or {column = "mode", values = {"1" = "level"}} (per sample)
    [meta.values.activity]       # optional: formatted value -> final value, per field
    walk = "level"

The pattern's optional groups ``date`` (``YYYYMMDD``) and ``clock`` (``HHMMSS``, ``HHMM``, or
without the hour's leading zero ``HMMSS``, ``HMM``) say when the file was recorded: the importer
writes them into each trial's sidecar as ``recorded`` (:mod:`exotraj.data.importer.recorded`).
Like every group they may also be used in the templates.

    [[layouts]]                  # one per file layout; the first that fits a file is used
    name = "logger v2"
    header = true                # the first row names the columns (false: give `columns`)
    match = ["*"]                # optional globs on the relative path
    time = {column = "t", unit = "s"}      # or {rate_hz = 100.0}: uniform rows, no time column
    [layouts.channels]           # canonical channel -> source column
    hip_flexion_angle_l_rad = {column = "hipL", unit = "deg", sign = -1, offset = 2.5}

A channel value is ``sign * scale * unit_factor * (raw - offset)``: ``offset`` is the raw
reading (source unit) at which the canonical channel is zero, ``scale`` converts raw counts.
``column`` may list alternatives (the first present is used). Every problem is a
:class:`~exotraj.errors.ConfigError` naming the map file and the key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from exotraj.data.channels import ACTIVITIES
from exotraj.data.importer.resample import INTERPOLANTS
from exotraj.data.importer.units import Unit, check_feeds, parse_unit
from exotraj.errors import ConfigError
from exotraj.validation import read_toml
from exotraj.timing import Timing

FORMAT = "exotraj-import-map"
VERSION = 1
RESERVED = ("time_s", "activity")
_NON_SI = ("_deg", "_deg_s", "_dps", "_g", "_mm", "_cm", "_ms", "_ms2", "_rpm", "_kNm", "_Nmm")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
META_FIELDS = ("subject", "trial", "condition", "activity")
BUILTIN_FIELDS = ("stem", "name", "parent", "path")


@dataclass(frozen=True)
class ChannelMap:
    """One canonical channel from one source column: ``sign * scale * unit.factor * (raw - offset)``."""

    channel: str
    columns: tuple[str, ...]
    unit: Unit
    sign: float = 1.0
    offset: float = 0.0
    scale: float = 1.0

    def convert(self, raw):
        return self.sign * self.scale * self.unit.factor * (raw - self.offset)


@dataclass(frozen=True)
class TimeMap:
    """Time stamps from ``column`` in ``unit``, or (no column) uniform rows at ``rate_hz``."""

    column: str | None = None
    unit: Unit | None = None
    rate_hz: float | None = None


@dataclass(frozen=True)
class FieldRule:
    """A subject/trial/condition/activity rule: a template over path fields, or a source column."""

    template: str | None = None
    column: str | None = None
    values: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Layout:
    name: str
    header: bool
    time: TimeMap
    channels: tuple[ChannelMap, ...]
    columns: tuple[str, ...] = ()  # headerless: the name of each column, in order
    match: tuple[str, ...] = ()  # path globs; empty = any file

    def source_columns(self, meta: "MetaMap") -> list[tuple[str, tuple[str, ...]]]:
        """(what, candidate columns) for every column this layout reads."""
        out = [(f"channel {c.channel!r}", c.columns) for c in self.channels]
        if self.time.column:
            out.append(("the time", (self.time.column,)))
        for f in META_FIELDS:
            rule = getattr(meta, f)
            if rule.column:
                out.append((f"the {f}", (rule.column,)))
        return out


@dataclass(frozen=True)
class MetaMap:
    pattern: re.Pattern | None
    subject: FieldRule
    trial: FieldRule
    condition: FieldRule
    activity: FieldRule


@dataclass(frozen=True)
class ResampleConfig:
    target_rate_hz: float
    max_gap_s: float
    min_duration_s: float = 0.0
    interpolant: str = "cubic"


@dataclass(frozen=True)
class ImportMap:
    path: str
    name: str
    include: tuple[str, ...]
    exclude: tuple[str, ...]
    resample: ResampleConfig
    meta: MetaMap
    layouts: tuple[Layout, ...]
    description: str = ""


# ---------------------------------------------------------------- validation helpers


class _Table:
    """A TOML table with its key path, so every error names the map file and the key."""

    def __init__(self, data: object, where: str, key: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: {key or 'the map'} must be a table, got {type(data).__name__}")
        self.data, self.where, self.key = data, where, key

    def name(self, k: str) -> str:
        return f"{self.key}.{k}" if self.key else k

    def check_keys(self, allowed: tuple[str, ...]) -> None:
        unknown = [k for k in self.data if k not in allowed]
        if unknown:
            raise ConfigError(f"{self.where}: unknown key(s) {[self.name(k) for k in unknown]}; "
                              f"allowed in {self.key or 'the top level'}: {list(allowed)}")

    def get(self, k: str, kind: type | tuple[type, ...], default: object = ..., required: bool = False):
        if k not in self.data:
            if required or default is ...:
                raise ConfigError(f"{self.where}: missing key {self.name(k)!r}")
            return default
        v = self.data[k]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if isinstance(v, bool) and bool not in kinds:
            raise ConfigError(f"{self.where}: {self.name(k)} must be {' or '.join(t.__name__ for t in kinds)}, got {v!r}")
        if float in kinds and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kinds):
            raise ConfigError(f"{self.where}: {self.name(k)} must be {' or '.join(t.__name__ for t in kinds)}, "
                              f"got {type(v).__name__} {v!r}")
        return v

    def table(self, k: str) -> "_Table":
        return _Table(self.data.get(k, {}), self.where, self.name(k))

    def strings(self, k: str, default: tuple[str, ...] = ()) -> tuple[str, ...]:
        v = self.get(k, (list, str), default=list(default))
        v = [v] if isinstance(v, str) else v
        if not all(isinstance(s, str) and s for s in v):
            raise ConfigError(f"{self.where}: {self.name(k)} must be a list of non-empty strings, got {v!r}")
        return tuple(v)


def _positive(t: _Table, k: str, default: float | None) -> float | None:
    v = t.get(k, float, default=default)
    if v is not None and not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{t.where}: {t.name(k)} must be a number > 0, got {v!r}")
    return v


def _channel_name(name: str, where: str) -> None:
    if name in RESERVED:
        raise ConfigError(f"{where}: {name!r} is a reserved column of the open format, not a channel")
    if not _NAME_RE.match(name):
        raise ConfigError(f"{where}: channel name {name!r} must be lower-case letters, digits and '_' "
                          "(canonical names, e.g. hip_flexion_angle_l_rad)")
    if name.endswith(_NON_SI):
        raise ConfigError(f"{where}: channel {name!r} names a non-SI unit; canonical channels are stored in SI "
                          "(_rad, _rad_s, _m_s2, _Nm): name the SI channel and give the source unit with 'unit'")


def _parse_channel(name: str, spec: object, where: str, key: str) -> ChannelMap:
    _channel_name(name, f"{where}: {key}")
    if isinstance(spec, str):
        spec = {"column": spec}
    t = _Table(spec, where, key)
    t.check_keys(("column", "unit", "sign", "offset", "scale"))
    cols = t.strings("column")
    if not cols:
        raise ConfigError(f"{where}: missing key {t.name('column')!r}")
    unit = parse_unit(t.get("unit", str, required=True), f"{where}: {t.name('unit')}")
    check_feeds(unit, name, f"{where}: {key}")
    sign = t.get("sign", (int, float), default=1)
    if sign not in (1, -1):
        raise ConfigError(f"{where}: {t.name('sign')} must be 1 or -1, got {sign!r}")
    offset = t.get("offset", float, default=0.0)
    scale = t.get("scale", float, default=1.0)
    for k, v in (("offset", offset), ("scale", scale)):
        if not math.isfinite(v):
            raise ConfigError(f"{where}: {t.name(k)} must be finite, got {v!r}")
    if scale == 0:
        raise ConfigError(f"{where}: {t.name('scale')} must not be 0")
    return ChannelMap(name, cols, unit, float(sign), offset, scale)


def _parse_time(spec: object, where: str, key: str) -> TimeMap:
    t = _Table(spec, where, key)
    t.check_keys(("column", "unit", "rate_hz"))
    column = t.get("column", str, default=None)
    rate = _positive(t, "rate_hz", None)
    if (column is None) == (rate is None):
        raise ConfigError(f"{where}: {key} needs exactly one of 'column' (time stamps, with 'unit') or "
                          "'rate_hz' (uniformly sampled rows)")
    if column is None:
        return TimeMap(rate_hz=rate)
    unit = parse_unit(t.get("unit", str, required=True), f"{where}: {t.name('unit')}")
    if unit.dimension != "time":
        raise ConfigError(f"{where}: {t.name('unit')} must be a time unit (s, ms, us, ns), got {unit.name!r}")
    return TimeMap(column=column, unit=unit)


def _parse_field(t: _Table, k: str, default: str, groups: set[str]) -> FieldRule:
    spec = t.data.get(k, default)
    values_t = t.table("values")
    values = values_t.get(k, dict, default={})
    if not all(isinstance(a, str) and isinstance(b, str) for a, b in values.items()):
        raise ConfigError(f"{t.where}: {values_t.name(k)} must map strings to strings")
    if isinstance(spec, str):
        names = {m.group(1) for m in re.finditer(r"\{(\w+)\}", spec)}
        unknown = sorted(names - groups - set(BUILTIN_FIELDS))
        if unknown:
            raise ConfigError(f"{t.where}: {t.name(k)} = {spec!r} uses {unknown}, which the pattern does not define; "
                              f"available: {sorted(groups) + list(BUILTIN_FIELDS)}")
        try:
            spec.format(**{n: "" for n in names})
        except (ValueError, IndexError, KeyError) as e:
            raise ConfigError(f"{t.where}: {t.name(k)} = {spec!r} is not a valid template ({e})") from None
        rule = FieldRule(template=spec, values=dict(values))
    else:
        ft = _Table(spec, t.where, t.name(k))
        ft.check_keys(("column", "values"))
        inline = ft.get("values", dict, default={})
        if not all(isinstance(a, str) and isinstance(b, str) for a, b in inline.items()):
            raise ConfigError(f"{t.where}: {ft.name('values')} must map strings to strings")
        rule = FieldRule(column=ft.get("column", str, required=True), values={**values, **inline})
    if k == "activity":
        bad = sorted({v for v in rule.values.values() if v not in ACTIVITIES})
        if bad:
            raise ConfigError(f"{t.where}: {values_t.name(k)} maps to unknown activity label(s) {bad}; "
                              f"known: {list(ACTIVITIES)}")
    return rule


def _parse_layout(spec: object, where: str, key: str) -> Layout:
    t = _Table(spec, where, key)
    t.check_keys(("name", "header", "columns", "match", "time", "channels"))
    name = t.get("name", str, default=key)
    header = t.get("header", bool, default=True)
    columns = t.strings("columns")
    if header and columns:
        raise ConfigError(f"{where}: {t.name('columns')} is only for header = false (the header names the columns)")
    if not header and not columns:
        raise ConfigError(f"{where}: {key} has header = false, so it needs 'columns' (the name of each column)")
    if len(set(columns)) != len(columns):
        raise ConfigError(f"{where}: {t.name('columns')} names a column twice")
    if "time" not in t.data:
        raise ConfigError(f"{where}: missing key {t.name('time')!r} (time stamps column or rate_hz)")
    time = _parse_time(t.data["time"], where, t.name("time"))
    ch = t.table("channels")
    if not ch.data:
        raise ConfigError(f"{where}: {t.name('channels')} maps no channel")
    channels = tuple(_parse_channel(n, s, where, ch.name(n)) for n, s in ch.data.items())
    layout = Layout(name, header, time, channels, columns, t.strings("match"))
    if not header:
        for c in channels:
            missing = [col for col in c.columns if col not in columns]
            if len(missing) == len(c.columns):
                raise ConfigError(f"{where}: {ch.name(c.channel)} reads column {c.columns[0]!r}, which "
                                  f"{t.name('columns')} does not name")
        if time.column and time.column not in columns:
            raise ConfigError(f"{where}: {t.name('time')} reads column {time.column!r}, which "
                              f"{t.name('columns')} does not name")
    return layout


def parse_map(data: dict, where: str) -> ImportMap:
    """Validate a parsed TOML map (``where`` names it in errors)."""
    top = _Table(data, where, "")
    top.check_keys(("format", "version", "name", "description", "files", "resample", "meta", "layouts"))
    if top.get("format", str, required=True) != FORMAT:
        raise ConfigError(f"{where}: 'format' must be {FORMAT!r}, got {data['format']!r}")
    version = top.get("version", int, required=True)
    if version != VERSION:
        raise ConfigError(f"{where}: 'version' is {version}; this exotraj reads import maps of version {VERSION}")
    files = top.table("files")
    files.check_keys(("include", "exclude"))
    include = files.strings("include", ("**/*",))
    exclude = files.strings("exclude")

    rs = top.table("resample")
    rs.check_keys(("target_rate_hz", "max_gap_s", "min_duration_s", "interpolant"))
    interpolant = rs.get("interpolant", str, default="cubic")
    if interpolant not in INTERPOLANTS:
        raise ConfigError(f"{where}: resample.interpolant must be one of {list(INTERPOLANTS)}, got {interpolant!r}")
    rate = _positive(rs, "target_rate_hz", Timing().rate_hz)
    max_gap = _positive(rs, "max_gap_s", 0.1)
    min_dur = rs.get("min_duration_s", float, default=0.0)
    if not (math.isfinite(min_dur) and min_dur >= 0):
        raise ConfigError(f"{where}: resample.min_duration_s must be a number >= 0, got {min_dur!r}")
    if max_gap < 2.0 / rate:
        raise ConfigError(f"{where}: resample.max_gap_s = {max_gap} s is below two target periods "
                          f"({2.0 / rate:g} s); no sampled log could be read")

    mt = top.table("meta")
    mt.check_keys(("pattern", *META_FIELDS, "values"))
    pattern_text = mt.get("pattern", str, default=None)
    pattern = None
    groups: set[str] = set()
    if pattern_text is not None:
        try:
            pattern = re.compile(pattern_text)
        except re.error as e:
            raise ConfigError(f"{where}: meta.pattern is not a valid regular expression ({e})") from None
        groups = set(pattern.groupindex)
    unknown_values = [k for k in mt.table("values").data if k not in META_FIELDS]
    if unknown_values:
        raise ConfigError(f"{where}: meta.values has unknown field(s) {unknown_values}; fields: {list(META_FIELDS)}")
    meta = MetaMap(
        pattern=pattern,
        subject=_parse_field(mt, "subject", "{parent}", groups),
        trial=_parse_field(mt, "trial", "{stem}", groups),
        condition=_parse_field(mt, "condition", "", groups),
        activity=_parse_field(mt, "activity", "unknown", groups),
    )
    for f in ("subject", "trial"):
        if getattr(meta, f).template == "":
            raise ConfigError(f"{where}: meta.{f} must not be empty")

    raw_layouts = data.get("layouts")
    if not isinstance(raw_layouts, list) or not raw_layouts:
        raise ConfigError(f"{where}: the map needs at least one [[layouts]] table")
    layouts = tuple(_parse_layout(s, where, f"layouts[{i}]") for i, s in enumerate(raw_layouts))
    return ImportMap(
        path=where,
        name=top.get("name", str, default=Path(where).stem),
        description=top.get("description", str, default=""),
        include=include,
        exclude=exclude,
        resample=ResampleConfig(rate, max_gap, min_dur, interpolant),
        meta=meta,
        layouts=layouts,
    )


def load_map(path: str | Path) -> ImportMap:
    """Read and validate an import map (TOML)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: import map file does not exist")
    data = read_toml(path, f"{path}: the import map")
    return parse_map(data, str(path))
