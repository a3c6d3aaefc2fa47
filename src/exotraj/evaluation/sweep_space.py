"""The search space of ``exotraj sweep``: a TOML file parsed into typed, validated parameters.

Each top-level table names one ``exotraj train`` option (``lr``, ``batch-size``, ``offset-aug``,
...); the tables under ``[set]`` name model config keys (what ``exotraj train --set KEY=VALUE``
sets)::

    [lr]
    kind = "log-float"        # int | float | log-float | categorical
    low = 3e-4
    high = 3e-3

    [offset-aug]
    kind = "float"
    low = 0.0
    high = 0.1
    step = 0.01               # optional, int and float only

    [set.alpha]
    kind = "float"
    low = 0.5
    high = 4.0

    [set.loss_weight]
    kind = "categorical"
    choices = ["label", "step"]

Every range end and choice is checked against the option's own validation
(:class:`~exotraj.models.train.TrainConfig`, the model's config dataclass) when the file is
read, so a bad value is refused with the key that holds it before any trial runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from exotraj.errors import ConfigError
from exotraj.validation import read_toml

KINDS = ("int", "float", "log-float", "categorical")

#: ``exotraj train`` options a search may vary: option -> (field, type); ``obs_steps`` is the
#: recipe's T_o, every other field is :class:`~exotraj.models.train.TrainConfig`'s
TRAIN_OPTIONS: dict[str, tuple[str, type]] = {
    "batch-size": ("batch_size", int), "lr": ("lr", float), "weight-decay": ("weight_decay", float),
    "warmup-steps": ("warmup_steps", int), "patience": ("patience", int), "offset-aug": ("offset_aug_rad", float),
    "amplitude-aug": ("amplitude_aug", float), "time-warp-aug": ("time_warp_aug", float), "ema": ("ema", float),
    "obs-steps": ("obs_steps", int),
}
#: options that are the trial budget, set for every trial by the sweep's own flags
BUDGET_OPTIONS = {"max-steps": "--max-steps", "max-minutes": "--trial-minutes", "threads": "--threads",
                  "val-every": "--val-every", "seed": "--seeds"}
_KEYS = {"int": {"kind", "low", "high", "step"}, "float": {"kind", "low", "high", "step"},
         "log-float": {"kind", "low", "high"}, "categorical": {"kind", "choices"}}
_TYPES = {"int": int, "float": float, "str": str, "bool": bool}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Param:
    """One searched parameter. ``name``: as in the space file (``lr``, ``set.alpha``); ``target``:
    ``"train"`` (an ``exotraj train`` option) or ``"set"`` (a model config key); ``key``: the
    TrainConfig field / ``obs_steps`` or the model key; ``flag``: the train option's name."""

    name: str
    target: str
    key: str
    kind: str
    low: float | None = None
    high: float | None = None
    step: float | None = None
    choices: tuple = ()

    @property
    def flag(self) -> str:
        return self.name if self.target == "train" else self.key

    def suggest(self, trial):
        """The value of this parameter in an Optuna trial (``trial.suggest_*``)."""
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), step=int(self.step or 1))
        if self.kind == "float":
            return trial.suggest_float(self.name, float(self.low), float(self.high), step=self.step)
        if self.kind == "log-float":
            return trial.suggest_float(self.name, float(self.low), float(self.high), log=True)
        return trial.suggest_categorical(self.name, list(self.choices))

    def describe(self) -> str:
        if self.kind == "categorical":
            return f"{self.name}: one of {list(self.choices)}"
        step = f" step {self.step}" if self.step is not None else ""
        return f"{self.name}: {self.kind} in [{self.low}, {self.high}]{step}"


@dataclass(frozen=True)
class SearchSpace:
    """The parameters of a sweep, in file order."""

    params: tuple[Param, ...]

    def __post_init__(self):
        if not self.params:
            raise ConfigError("the search space names no parameter")
        names = [p.name for p in self.params]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"search space: parameter(s) {dup} given twice")

    def suggest(self, trial) -> dict:
        """``{name: value}`` of every parameter for one trial."""
        return {p.name: p.suggest(trial) for p in self.params}

    def split(self, values: dict) -> tuple[dict, dict]:
        """``(train fields, model keys)`` of a trial's ``{name: value}``."""
        train, model = {}, {}
        for p in self.params:
            if p.name in values:
                (train if p.target == "train" else model)[p.key] = values[p.name]
        return train, model

    def by_name(self, name: str) -> Param:
        return next(p for p in self.params if p.name == name)

    def to_dict(self) -> dict:
        return {p.name: {k: v for k, v in (("kind", p.kind), ("low", p.low), ("high", p.high), ("step", p.step),
                                             ("choices", list(p.choices) or None)) if v is not None}
                for p in self.params}


def _model_fields(model: str) -> dict[str, type | None]:
    from exotraj.models.registry import CONFIGS

    if model not in CONFIGS:
        raise ConfigError(f"unknown predictor {model!r}; known: {', '.join(CONFIGS)}")
    return {f.name: _TYPES.get(str(f.type).split(" ")[0]) for f in fields(CONFIGS[model])}


def _check_kind(where: str, kind: str, typ: type | None, choices) -> None:
    """The parameter's kind (and choices) must fit the option's type."""
    if typ is None:
        raise ConfigError(f"{where}: this option cannot be searched (not a number, string or boolean)")
    if kind == "categorical":
        ok = {int: _is_int, float: _is_real, str: lambda v: isinstance(v, str),
              bool: lambda v: isinstance(v, bool)}[typ]
        bad = [c for c in choices if not ok(c)]
        if bad:
            raise ConfigError(f"{where}: choices {bad} are not of the option's type ({typ.__name__})")
    elif typ is int and kind != "int":
        raise ConfigError(f"{where}: the option is an integer: kind must be 'int' or 'categorical', got {kind!r}")
    elif typ in (str, bool):
        raise ConfigError(f"{where}: the option is a {typ.__name__}: kind must be 'categorical', got {kind!r}")


def _param(name: str, spec, model: str, model_fields: dict) -> Param:
    where = f"search space [{name}]"
    if not isinstance(spec, dict):
        raise ConfigError(f"{where}: expected a table (kind = ..., low/high or choices), got {spec!r}")
    if name.startswith("set."):
        target, key = "set", name[4:]
        if key not in model_fields:
            raise ConfigError(f"{where}: {key!r} is not a {model} config key; known: {sorted(model_fields)}")
        typ = model_fields[key]
    else:
        target = "train"
        if name in BUDGET_OPTIONS:
            raise ConfigError(f"{where}: {name} is the trial budget, set by the sweep's {BUDGET_OPTIONS[name]}, "
                              f"not a search parameter")
        opt = TRAIN_OPTIONS.get(name) or TRAIN_OPTIONS.get(name.replace("_", "-"))
        if opt is None:
            raise ConfigError(f"{where}: {name!r} is not a searchable train option; options: "
                              f"{', '.join(TRAIN_OPTIONS)}, or set.KEY for a model key")
        key, typ = opt
        name = name.replace("_", "-")
    kind = spec.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    unknown = sorted(set(spec) - _KEYS[kind])
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown} for kind {kind!r}; allowed: {sorted(_KEYS[kind])}")
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, list) or not choices:
            raise ConfigError(f"{where}: choices must be a non-empty list, got {choices!r}")
        if any(not isinstance(c, (str, int, float, bool)) for c in choices):
            raise ConfigError(f"{where}: choices must be strings, numbers or booleans, got {choices!r}")
        if len({repr(c) for c in choices}) != len(choices):
            raise ConfigError(f"{where}: choices repeat a value: {choices!r}")
        _check_kind(where, kind, typ, choices)
        return Param(name, target, key, kind, choices=tuple(choices))
    for k in ("low", "high"):
        if k not in spec:
            raise ConfigError(f"{where}: kind {kind!r} needs low and high; {k} is missing")
    low, high, step = spec["low"], spec["high"], spec.get("step")
    is_num = _is_int if kind == "int" else _is_real
    for k, v in (("low", low), ("high", high)) + ((("step", step),) if step is not None else ()):
        if not is_num(v):
            raise ConfigError(f"{where}: {k} must be {'an integer' if kind == 'int' else 'a finite number'}, "
                              f"got {v!r}")
    if kind == "int" and low > high or kind != "int" and not low < high:
        raise ConfigError(f"{where}: low ({low}) must be {'<=' if kind == 'int' else '<'} high ({high})")
    if kind == "log-float" and low <= 0:
        raise ConfigError(f"{where}: a log-float range must be positive, got low = {low}")
    if step is not None and step <= 0:
        raise ConfigError(f"{where}: step must be > 0, got {step}")
    _check_kind(where, kind, typ, ())
    return Param(name, target, key, kind, low=low, high=high, step=step)


def _check_values(p: Param, model: str, preset: str, fixed: dict) -> None:
    """Each range end / choice through the option's own validation, the fixed overrides applied."""
    from exotraj.models.registry import make_config
    from exotraj.models.train import TrainConfig
    from exotraj.timing import Timing

    values = list(p.choices) if p.kind == "categorical" else [p.low, p.high]
    for v in values:
        try:
            if p.target == "set":
                make_config(model, preset, **dict(fixed, **{p.key: v}))
            elif p.key == "obs_steps":
                Timing(obs_steps=v)
            else:
                TrainConfig(**{p.key: v})
        except ConfigError as e:
            raise ConfigError(f"search space [{p.name}]: value {v!r} is refused: {e}") from None


def parse_space(d: dict, model: str, preset: str = "cpu", fixed: dict | None = None) -> SearchSpace:
    """A :class:`SearchSpace` from the TOML document ``d`` for predictor ``model`` (``fixed``:
    the model keys every trial sets, e.g. the sweep's ``--set``)."""
    mf = _model_fields(model)
    params = []
    for name, spec in d.items():
        if name == "set":
            if not isinstance(spec, dict) or not all(isinstance(v, dict) for v in spec.values()):
                raise ConfigError("search space [set]: expected tables [set.KEY] of model keys")
            params += [_param(f"set.{k}", v, model, mf) for k, v in spec.items()]
        else:
            params.append(_param(name, spec, model, mf))
    space = SearchSpace(tuple(params))
    fixed = dict(fixed or {})
    clash = sorted(p.key for p in space.params if p.target == "set" and p.key in fixed)
    if clash:
        raise ConfigError(f"model key(s) {clash} are both searched and fixed by --set")
    for p in space.params:
        _check_values(p, model, preset, fixed)
    return space


def load_space(path: str | Path, model: str, preset: str = "cpu", fixed: dict | None = None) -> SearchSpace:
    """Read and validate the search space file ``path`` (TOML)."""
    path = Path(path)
    d = read_toml(path, "search space file")
    try:
        return parse_space(d, model, preset, fixed)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
