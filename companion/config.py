"""`companion run --config FILE`: the daemon's settings in a TOML file, under its flags.

The file is the command line written down: each top-level key is one of `companion run`'s
options by the name argparse stores it under (its *dest*: the long option without its dashes,
'-' as '_'; ``--max-time-s`` is ``max_time_s``, ``--timeout`` is ``timeout_s``, ``--no-signing``
is ``signing = false``), and its value is what the option would be given. A flag given on the
command line wins over the file; what neither gives keeps the option's default. The mapping is
generic over the parser, so an option added to `companion run` is a key of the file at once.
docs/daemon.md describes the file; docs/examples/daemon.toml is an example.

How "given on the command line" is told apart from "left at its default": `defer_defaults`
replaces each option's default with a stand-in (`_Unset` and its list and count kinds, which
argparse's own append and count actions accept), and `resolve_args` puts the file's value or
the real default in place of every stand-in left after parsing. Options marked required are
checked there too (they may come from the file).

Validated on load (`load_config` -> `RunConfig`, frozen): an unknown key, a table, a value of
the wrong type, one not among the option's choices or out of its range is one `ConfigError`
line: ``FILE:LINE: key: what is wrong``.
"""

from __future__ import annotations

import argparse
import difflib
import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from companion.errors import CompanionError
from mission_io.errors import LinkError
from mission_io.link import parse_url

#: the namespace attribute holding the table of configurable options (`defer_defaults`)
_OPTIONS = "_config_options"
#: options that are not settings (the file itself, argparse's own)
_NOT_SETTINGS = frozenset({"help", "config", "version"})


class ConfigError(CompanionError, ValueError):
    """A --config file that cannot be read or holds a bad key or value (one line, says where)."""


class _Unset:
    """An option's default while parsing: the option was not given on the command line."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<not given>"


class _UnsetList(list[Any]):
    """The default of an append/extend option: argparse copies it (`copy.copy`) before its
    first append, and the copy is a plain list, so a given option is told apart."""

    def __copy__(self) -> list[Any]:
        return list(self)


class _UnsetCount(int):
    """The default of a count option: its first `+ 1` makes a plain int."""


_UNSET = _Unset()


def _is_unset(value: Any) -> bool:
    return isinstance(value, _Unset | _UnsetList | _UnsetCount)


@dataclass(frozen=True)
class _Option:
    """One configurable option: its action, real default, and whether it is required."""

    action: argparse.Action
    default: Any
    required: bool

    @property
    def flag(self) -> str:
        long = [s for s in self.action.option_strings if s.startswith("--")]
        return long[0] if long else self.action.option_strings[0]


_STORE_KINDS = (argparse._StoreAction, argparse._StoreConstAction,
                argparse.BooleanOptionalAction)
_LIST_KINDS = (argparse._AppendAction, argparse._AppendConstAction,
               argparse._ExtendAction)


def defer_defaults(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make every option of `parser` configurable (see the module docstring); returns it.
    Call it once the parser has all its options (the last thing its builder does)."""
    table: dict[str, _Option] = {}
    for action in parser._actions:
        if action.dest in _NOT_SETTINGS or action.dest == argparse.SUPPRESS \
                or not action.option_strings or _is_unset(action.default):
            continue
        stand_in: Any
        if isinstance(action, _STORE_KINDS):
            stand_in = _UNSET
        elif isinstance(action, _LIST_KINDS):
            stand_in = _UnsetList()
        elif isinstance(action, argparse._CountAction):
            stand_in = _UnsetCount(0)
        else:
            continue  # an action of its own kind: not configurable
        table[action.dest] = _Option(action, action.default, action.required)
        action.default = stand_in
        action.required = False  # it may come from the file: `resolve_args` checks
    parser.set_defaults(**{_OPTIONS: MappingProxyType(table)})
    return parser


@dataclass(frozen=True)
class RunConfig:
    """A loaded, validated --config file: `values` by option dest (as argparse would store
    them), and the line each key is on (for later messages)."""

    path: Path
    values: Mapping[str, Any]
    lines: Mapping[str, int]

    def where(self, key: str) -> str:
        line = self.lines.get(key)
        return f"{self.path}:{line}" if line is not None else str(self.path)


def _key_lines(text: str) -> dict[str, int]:
    """The line of each top-level `key = ...` (bare or quoted keys), 1-based; tables end the
    top level."""
    lines: dict[str, int] = {}
    pattern = re.compile(r"""^\s*(?:"([^"]+)"|'([^']+)'|([A-Za-z0-9_-]+))\s*=""")
    for number, line in enumerate(text.splitlines(), start=1):
        if line.lstrip().startswith("["):
            break
        match = pattern.match(line)
        if match is not None:
            key = next(g for g in match.groups() if g is not None)
            lines.setdefault(key, number)
    return lines


def _table_line(text: str, name: str) -> int | None:
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped.startswith("[") and stripped.strip("[]").strip().strip("\"'") == name:
            return number
        if re.match(rf"^\s*{re.escape(name)}\s*=", line):
            return number
    return None


def _positive(value: Any) -> str | None:
    return None if math.isfinite(value) and value > 0 else "must be a number > 0"


def _non_negative(value: Any) -> str | None:
    return None if math.isfinite(value) and value >= 0 else "must be a number >= 0"


def _at_least_one(value: Any) -> str | None:
    return None if value >= 1 else "must be >= 1"


def _url(value: Any) -> str | None:
    try:
        parse_url(value)
    except LinkError as exc:
        return str(exc)
    return None


#: range checks for the options whose meaning this module knows (others: type and choices)
CHECKS: dict[str, Callable[[Any], str | None]] = {
    "connect": _url, "timeout_s": _positive, "max_time_s": _positive,
    "return_agl_m": _positive, "status_hz": _non_negative, "heartbeat_hz": _positive,
    "lanes": _at_least_one,
}


def _scalar(option: _Option, value: Any) -> Any:
    """`value` from the file as the option's type makes it; ValueError saying why not."""
    kind = option.action.type
    if isinstance(value, bool):
        name = _type_name(kind)
        raise ValueError(f"expected {'an' if name[0] in 'aeiou' else 'a'} {name}, not "
                         "true/false")
    if kind is None or kind is str:
        if not isinstance(value, str):
            raise ValueError(f"expected a string, not {value!r}")
        return value
    if kind is int:
        if not isinstance(value, int):
            raise ValueError(f"expected an integer, not {value!r}")
        return value
    if kind is float:
        if not isinstance(value, int | float):
            raise ValueError(f"expected a number, not {value!r}")
        return float(value)
    if not isinstance(value, str | int | float):
        raise ValueError(f"expected a string or a number, not {value!r}")
    try:
        convert: Any = kind
        return convert(value if isinstance(value, str) else str(value))
    except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
        raise ValueError(f"{value!r}: {exc}") from None


def _type_name(kind: Any) -> str:
    return {None: "string", str: "string", int: "integer", float: "number"}.get(
        kind, getattr(kind, "__name__", "value"))


def _value(option: _Option, value: Any) -> Any:
    """The file's `value` for `option` as argparse would have stored it; ValueError if bad."""
    action = option.action
    if isinstance(action, argparse._StoreConstAction | argparse.BooleanOptionalAction):
        if not isinstance(value, bool):
            raise ValueError(f"expected true or false, not {value!r}")
        if isinstance(action, argparse.BooleanOptionalAction) or isinstance(action.const, bool):
            return value
        return action.const if value else option.default
    if isinstance(action, argparse._CountAction):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"expected a count (an integer >= 0), not {value!r}")
        return value
    many = isinstance(action, _LIST_KINDS) or action.nargs in ("+", "*") or \
        isinstance(action.nargs, int)
    if many:
        if not isinstance(value, list):
            raise ValueError(f"expected a list, e.g. [{value!r}], not {value!r}")
        converted = [_scalar(option, v) for v in value]
        for item in converted:
            _check_choice(action, item)
        return converted
    converted = _scalar(option, value)
    _check_choice(action, converted)
    return converted


def _check_choice(action: argparse.Action, value: Any) -> None:
    if action.choices is not None and value not in action.choices:
        raise ValueError(f"{value!r} is not one of {', '.join(map(str, action.choices))}")


def load_config(path: str | Path, options: Mapping[str, Any]) -> RunConfig:
    """Read and check the --config file at `path` against `options` (the table
    `defer_defaults` made); `ConfigError` for the first problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"--config {path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"--config {path}: not UTF-8 text (TOML)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        found = re.search(r"\(at line (\d+), column \d+\)", message)
        if found is not None:
            raise ConfigError(f"{path}:{found[1]}: not valid TOML: "
                              f"{message[:found.start()].strip()}") from None
        raise ConfigError(f"{path}: not valid TOML: {message}") from None
    lines = _key_lines(text)
    values: dict[str, Any] = {}
    for key, raw in data.items():
        where = f"{path}:{lines[key]}" if key in lines else str(path)
        option = options.get(key)
        if isinstance(raw, dict):
            line = _table_line(text, key)
            where = f"{path}:{line}" if line is not None else str(path)
            raise ConfigError(f"{where}: [{key}]: tables are not used: every setting is a "
                              "top-level key (docs/daemon.md)")
        if option is None:
            near = difflib.get_close_matches(key, list(options), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else \
                " (keys are the options' names, '_' for '-': e.g. max_time_s)"
            raise ConfigError(f"{where}: {key}: unknown key: not an option of companion run"
                              + hint)
        try:
            value = _value(option, raw)
        except ValueError as exc:
            raise ConfigError(f"{where}: {key}: {exc}") from None
        check = CHECKS.get(key)
        problem = check(value) if check is not None and value is not None else None
        if problem is not None:
            raise ConfigError(f"{where}: {key} = {raw!r}: {problem}")
        values[key] = value
    return RunConfig(path, MappingProxyType(values), MappingProxyType(lines))


def resolve_args(args: argparse.Namespace) -> RunConfig | None:
    """Put the --config file's values, or the real defaults, in place of every option not
    given on the command line (in place; once); check the required options. Returns the
    loaded config (None without --config). `ConfigError` for a bad file or a missing option."""
    if getattr(args, "_config_resolved", False):
        loaded: RunConfig | None = getattr(args, "_config", None)
        return loaded
    options: Mapping[str, _Option] = getattr(args, _OPTIONS, MappingProxyType({}))
    path = getattr(args, "config", None)
    config = load_config(path, options) if path is not None else None
    missing = []
    from_file = set()
    for dest, option in options.items():
        if not _is_unset(getattr(args, dest, _UNSET)):
            continue  # given on the command line
        if config is not None and dest in config.values:
            setattr(args, dest, config.values[dest])
            from_file.add(dest)
        else:
            setattr(args, dest, option.default)
            if option.required:
                missing.append(option)
    if missing:
        names = ", ".join(o.flag for o in missing)
        keys = ", ".join(o.action.dest for o in missing)
        raise ConfigError(f"{names} {'is' if len(missing) == 1 else 'are'} required (on the "
                          f"command line, or as {keys} in a --config file)")
    args._config_resolved = True
    args._config = config
    args._config_from = frozenset(from_file)
    return config


def given_by(args: argparse.Namespace, dest: str) -> str:
    """How to name option `dest` in a message: its flag, or ``FILE:LINE: key`` when the value
    came from the --config file."""
    config: RunConfig | None = getattr(args, "_config", None)
    options: Mapping[str, _Option] = getattr(args, _OPTIONS, MappingProxyType({}))
    option = options.get(dest)
    flag = option.flag if option is not None else "--" + dest.replace("_", "-")
    if config is not None and dest in getattr(args, "_config_from", ()):
        return f"{config.where(dest)}: {dest}"
    return flag


__all__ = ["CHECKS", "ConfigError", "RunConfig", "defer_defaults", "given_by", "load_config",
           "resolve_args"]
