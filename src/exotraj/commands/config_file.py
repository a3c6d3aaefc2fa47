"""``--config FILE.toml`` for a command: the file's keys are the command's options (``lr = 1e-3``,
``batch-size = 64``, ``train-subjects = "AB01,AB02"`` or a list, ``no-progress = true``) and a
``[set]`` table holds model keys (``--set KEY=VALUE``). The file sets the defaults of those options
before the command line is parsed, so flags given on the command line override it, and an
option the file gives is no longer required on the command line. ``exotraj sweep`` writes its best
configuration in this form.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from exotraj.errors import ConfigError
from exotraj.validation import read_toml


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, metavar="FILE.toml",
                   help="options from a TOML file (keys = option names, [set] = model keys); flags override it")
    p._exotraj_options_file = True  # what apply_config looks for: another --config may mean something else


def _config_path(argv: list[str]) -> str | None:
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--config="):
            return a.split("=", 1)[1]
    return None


def _action(sp: argparse.ArgumentParser, key: str):
    flag = "--" + key.replace("_", "-")
    for a in sp._actions:
        if flag in a.option_strings:
            return a
    return None


def _value(a: argparse.Action, key: str, v, where: str):
    """The TOML value ``v`` of option ``key`` as argparse would have produced it."""
    bad = ConfigError(f"{where}: {key} = {v!r} is not a valid value")
    if isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: {key} is a switch: true or false, got {v!r}")
        return v if isinstance(a, argparse._StoreTrueAction) else not v
    if isinstance(a, argparse._AppendAction):
        items = v if isinstance(v, list) else [v]
        if not all(isinstance(x, str) for x in items):
            raise ConfigError(f"{where}: {key} must be a string or a list of strings, got {v!r}")
        return list(items)
    if a.type is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{where}: {key} must be an integer, got {v!r}")
    elif a.type is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ConfigError(f"{where}: {key} must be a number, got {v!r}")
        v = float(v)
    elif a.type is None:
        if isinstance(v, list) and all(isinstance(x, str) for x in v):
            v = ",".join(v)  # subject lists: the comma-separated form of the flag
        elif not isinstance(v, str):
            raise ConfigError(f"{where}: {key} must be a string, got {v!r}")
    else:
        try:
            v = a.type(v)
        except (TypeError, ValueError):
            raise bad from None
    if a.choices is not None and v not in a.choices:
        raise ConfigError(f"{where}: {key} must be one of {list(a.choices)}, got {v!r}")
    return v


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def read_config(path: str | Path, sp: argparse.ArgumentParser) -> dict:
    """``{dest: value}`` of the options in the TOML file ``path`` for the (sub)parser ``sp``."""
    path = Path(path)
    where = f"--config {path}"
    d = read_toml(path, where)
    out: dict = {}
    sets: list[str] = []
    for key, v in d.items():
        if key == "set":
            if isinstance(v, dict):
                for k, x in v.items():
                    if isinstance(x, (dict, list)):
                        raise ConfigError(f"{where}: [set] {k} must be a number, string or boolean, got {x!r}")
                    sets.append(f"{k}={_scalar(x)}")
                continue
        a = _action(sp, key)
        if a is None or a.dest in ("config", "help"):
            known = sorted(s[2:] for x in sp._actions for s in x.option_strings
                           if s.startswith("--") and x.dest not in ("config", "help"))
            raise ConfigError(f"{where}: unknown option {key!r}; options: {', '.join(known)}, [set]")
        out[a.dest] = _value(a, key, v, where)
    if sets:
        out["set"] = out.get("set", []) + sets
    return out


def apply_config(parser: argparse.ArgumentParser, argv: list[str] | None) -> None:
    """When the command line names ``--config FILE`` for a sub-command that takes it, make the
    file's options that sub-command's defaults (and not required) before it is parsed."""
    argv = list(sys.argv[1:] if argv is None else argv)
    path = _config_path(argv)
    if path is None:
        return
    cmd = next((a for a in argv if not a.startswith("-")), None)
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    sp = subs[0].choices.get(cmd) if subs and cmd else None
    if sp is None or not getattr(sp, "_exotraj_options_file", False):
        return  # argparse reports the unknown flag
    defaults = read_config(path, sp)
    for a in sp._actions:
        if a.dest in defaults:
            a.required = False
    sp.set_defaults(**defaults)
