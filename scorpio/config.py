"""Loading and validating the project's plain-text configuration files (TOML).

Scenario, controller-parameter, batch and signal-map files are all validated with the
same small schema mechanism, so that every mistake is reported the same way: one line
naming the file, the key, what was expected and what was found.

A schema is a ``dict`` mapping each allowed key to a :class:`Field` or to a nested
schema ``dict`` (a TOML table). Unknown keys are errors: a typo must never be ignored.
"""

from __future__ import annotations

import difflib
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from scorpio.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_REQUIRED = object()

#: largest seed: seeds are stored as int64 (Parquet, JSON readers); numpy takes any int >= 0
MAX_SEED = 2**63 - 1
#: limits of a configuration file: a TOML file is read whole and parsed recursively, so a
#: huge file or a deeply nested value (RecursionError in tomllib) is refused up front
MAX_TOML_BYTES = 16 * 1024 * 1024
MAX_TOML_DEPTH = 32


def check_seed(seed: object, where: str = "--seed") -> int:
    """A run's seed: an integer in [0, 2**63 - 1]; a one-line ConfigError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{where}: expected an integer in [0, 2**63 - 1], got {seed!r}")
    return seed


@dataclass(frozen=True)
class Field:
    """One allowed key of a configuration table.

    Parameters
    ----------
    kind : type or tuple of types
        Accepted Python type(s) after TOML parsing (``float`` also accepts ``int``).
    default : object, optional
        Value used when the key is absent; without it the key is required.
    min, max : float, optional
        Inclusive bounds for numbers.
    choices : tuple, optional
        The allowed values.
    doc : str
        What the key means, with its unit.
    """

    kind: type | tuple[type, ...]
    default: Any = _REQUIRED
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    doc: str = ""

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED

    def expected(self) -> str:
        kinds = self.kind if isinstance(self.kind, tuple) else (self.kind,)
        text = " or ".join(_type_name(k) for k in kinds)
        if self.choices is not None:
            text = "one of " + ", ".join(repr(c) for c in self.choices)
        if self.min is not None and self.max is not None:
            text += f" in [{self.min}, {self.max}]"
        elif self.min is not None:
            text += f" >= {self.min}"
        elif self.max is not None:
            text += f" <= {self.max}"
        return text


def _type_name(kind: type) -> str:
    return {float: "a number", int: "an integer", bool: "true/false", str: "a string",
            list: "a list", dict: "a table"}.get(kind, kind.__name__)


@lru_cache(maxsize=256)
def _parse_toml(data: bytes) -> dict:
    return tomllib.loads(data.decode("utf-8"))


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; any I/O or syntax problem is a one-line :class:`ConfigError`.

    Parsed files are cached by their content (the file is read every time, so an
    edited file is always seen): a batch reads the same scenario and controller files
    for every run, and parsing them was ~3 ms of a 50 ms run. Callers get their own
    copy.
    """
    return copy_tree(toml_tree(path))


def toml_tree(path: str | Path) -> dict:
    """:func:`load_toml` without the copy: the parsed tree of the file's bytes, the
    same object for every read of the same content (so a caller may cache what it
    derives from it by the tree's identity, holding the tree). Shared: not to be
    changed."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_TOML_BYTES + 1)
        if len(data) > MAX_TOML_BYTES:
            raise ConfigError(f"{p}: larger than {MAX_TOML_BYTES // 2**20} MiB, "
                              "not a configuration file")
        if _too_deep(data):
            raise ConfigError(f"{p}: nested deeper than {MAX_TOML_DEPTH} levels (arrays "
                              "or inline tables), not a configuration file")
        tree = _parse_toml(data)
        deep = _deep_key(data)
        if deep is not None:  # dotted keys ([a.b.c...]): deepcopy recursed past the limit
            raise ConfigError(f"{p}: key '{deep}': nested deeper than {MAX_TOML_DEPTH} "
                              "levels, not a configuration file")
        return tree
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file, expected TOML") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None


def dotted(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested configuration tree flattened to ``{"section.key": value}`` (the form
    ``--set`` overrides and parameter files' keys take); tables only are descended, a list
    is a value."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def copy_tree(tree: Any) -> Any:
    """A copy of a configuration tree (nested dicts and lists, as TOML gives them and
    :func:`validate` returns them): what ``copy.deepcopy`` gives for it, several times
    faster (deepcopy's memo and dispatch cost more than copying a few hundred small
    containers, and a batch copies its scenario and controller files for every run).
    Other values are shared, not copied: TOML's are immutable (str, int, float, bool,
    dates and times). The depth is bounded by the checks of :func:`load_toml`."""
    if isinstance(tree, dict):
        return {k: copy_tree(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [copy_tree(v) for v in tree]
    return tree


@lru_cache(maxsize=256)
def _deep_key(data: bytes) -> str | None:
    """The first dotted key (shortened) of TOML ``data`` (parsed) nested deeper than
    :data:`MAX_TOML_DEPTH` tables, or None; walked without recursion."""
    stack: list[tuple[Any, tuple[str, ...]]] = [(_parse_toml(data), ())]
    while stack:
        node, keys = stack.pop()
        if len(keys) > MAX_TOML_DEPTH:
            return ".".join(keys[:3]) + "..."
        if isinstance(node, dict):
            stack.extend((v, (*keys, str(k))) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, keys) for v in node)
    return None


@lru_cache(maxsize=256)
def _too_deep(data: bytes) -> bool:
    """True if TOML ``data`` nests deeper than :data:`MAX_TOML_DEPTH` (checked before
    tomllib parses it).

    tomllib parses arrays and inline tables recursively: ``[[[[...]]]]`` a few thousand
    deep raised RecursionError (a traceback). The brackets and braces outside strings
    and comments are counted here (a cheap upper bound of the nesting).
    """
    if data.count(b"[") + data.count(b"{") <= MAX_TOML_DEPTH:
        return False
    depth = 0
    quote = None
    comment = False
    i, n = 0, len(data)
    while i < n:
        c = data[i]
        if comment:
            comment = c != 0x0A
        elif quote is not None:
            if data.startswith(quote, i):
                i += len(quote) - 1
                quote = None
            elif c == 0x5C and quote[:1] == b'"':  # backslash escape in basic strings
                i += 1
        elif c == 0x23:  # '#'
            comment = True
        elif c in (0x22, 0x27):  # '"' or "'"
            quote = data[i:i + 3] if data[i:i + 3] in (b'"""', b"'''") else data[i:i + 1]
            i += len(quote) - 1
        elif c in (0x5B, 0x7B):  # '[' '{'
            depth += 1
            if depth > MAX_TOML_DEPTH:
                return True
        elif c in (0x5D, 0x7D):
            depth = max(0, depth - 1)
        i += 1
    return False


def check_value(value: Any, field: Field, where: str) -> Any:
    """Check one value against its field; return it (ints widened to float)."""
    kinds = field.kind if isinstance(field.kind, tuple) else (field.kind,)
    ok = False
    for k in kinds:
        if k is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
            ok = True
            break
        if k is int and isinstance(value, int) and not isinstance(value, bool):
            ok = True
            break
        if k not in (float, int) and isinstance(value, k):
            ok = True
            break
    if not ok:
        raise ConfigError(f"{where}: expected {field.expected()}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    if field.choices is not None and value not in field.choices:
        raise ConfigError(f"{where}: expected {field.expected()}, got {value!r}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if (field.min is not None and value < field.min) or (
            field.max is not None and value > field.max
        ):
            raise ConfigError(f"{where}: expected {field.expected()}, got {value!r}")
    return value


def validate(data: Mapping, schema: Mapping, source: str, prefix: str = "") -> dict:
    """Validate ``data`` against ``schema``; return a new dict with defaults filled in.

    Errors name ``source`` (usually the file) and the dotted key, e.g.
    ``data/scenarios/push.toml: key 'push.peak': expected a number >= 0, got -3``.
    """
    # (type(...) is dict first: a dict is the usual table, and isinstance against the
    # Mapping ABC cost more than the check itself)
    if type(data) is not dict and not isinstance(data, Mapping):
        where = f"{source}: key '{prefix.rstrip('.')}'" if prefix else source
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    out: dict = {}
    for key in data:
        if key not in schema:
            allowed = ", ".join(sorted(schema))
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}' (allowed: {allowed})"
            )
    for key, spec in schema.items():
        if type(spec) is not Field and isinstance(spec, Mapping):
            out[key] = validate(data.get(key, {}), spec, source, f"{prefix}{key}.")
            continue
        if key not in data:
            if spec.required:
                raise ConfigError(f"{source}: key '{prefix}{key}': missing, expected "
                                  f"{spec.expected()}")
            out[key] = spec.default
            continue
        value = data[key]
        # the common case, a number in range for a number key, without check_value's
        # general path (what it returns for it: the value itself)
        if (type(value) is float and spec.kind is float and spec.choices is None
                and math.isfinite(value) and (spec.min is None or value >= spec.min)
                and (spec.max is None or value <= spec.max)):
            out[key] = value
            continue
        out[key] = check_value(value, spec, f"{source}: key '{prefix}{key}'")
    return out


def parse_assignment(text: str, source: str = "--set") -> tuple[str, Any]:
    """Parse one ``KEY=VALUE`` from the command line: the one ``--set`` rule of every command.

    The text is split at the first ``=``; the key is stripped and must not be empty; the
    value (stripped) is read as a TOML value — ``0.5``, ``1e-5``, ``3`` (an integer),
    ``true`` / ``false`` (lower case), ``"text"``, ``[1, 2]``, ``{uniform = [0, 1]}`` — and
    a value that is not valid TOML is taken as a plain string (``name=abc``). Whether the
    value fits the key (its type and range) is checked by the command against the same
    schema as its files, so ``--set k=V`` and ``k = V`` in a file mean the same.
    See ``docs/cli.md``.

    ``"k=0.5"`` gives ``("k", 0.5)``; ``"name=abc"`` gives ``("name", "abc")``.
    """
    if "=" not in text:
        raise ConfigError(f"{source}: expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"{source}: expected KEY=VALUE, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def parse_assignments(items: Sequence[str] | Mapping[str, Any] | None,
                      source: str = "--set") -> dict[str, Any]:
    """Several ``--set KEY=VALUE`` (:func:`parse_assignment`) as ``{key: value}``; a later
    assignment of the same key wins. A mapping (from Python callers) is returned as a
    copy, its values as given."""
    if not items:
        return {}
    if isinstance(items, Mapping):
        return dict(items)
    return dict(parse_assignment(it, source) for it in items)


def check_random(spec: Any, where: str, number_allowed: bool = False) -> tuple[str, float, float]:
    """Validate a random value ``{uniform = [lo, hi]}`` or ``{normal = [mean, std]}``.

    Used by scenario files (event values) and batch files (Monte Carlo draws); returns
    ``(kind, a, b)``. ``number_allowed`` only changes the message (a plain number is
    also accepted where the caller says so).
    """
    alt = "a number or " if number_allowed else ""
    if (not isinstance(spec, Mapping) or len(spec) != 1
            or next(iter(spec)) not in ("uniform", "normal")):
        raise ConfigError(f"{where}: expected {alt}{{uniform = [lo, hi]}} or "
                          f"{{normal = [mean, std]}}, got {spec!r}")
    kind, args = next(iter(spec.items()))
    if (not isinstance(args, list) or len(args) != 2
            or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
            or not all(math.isfinite(a) for a in args)):
        raise ConfigError(f"{where}.{kind}: expected two finite numbers, got {args!r}")
    if kind == "uniform" and (args[0] > args[1] or not math.isfinite(args[1] - args[0])):
        raise ConfigError(f"{where}.uniform: expected lo <= hi (and hi - lo finite), "
                          f"got {args!r}")
    if kind == "normal" and args[1] < 0:
        raise ConfigError(f"{where}.normal: expected std >= 0, got {args!r}")
    return kind, float(args[0]), float(args[1])


def draw_random(kind: str, a: float, b: float, rng: Any) -> float:
    """One draw of a value checked by :func:`check_random`, from a numpy Generator."""
    return float(rng.uniform(a, b) if kind == "uniform" else rng.normal(a, b))


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``choices`` to a mistyped ``name``
    (``difflib.get_close_matches``, its default cutoff 0.6), or ``""``."""
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_choice(name: str, choices: Sequence[str], what: str, source: str) -> str:
    """``name`` if it is one of ``choices``, else a one-line :class:`ConfigError`
    naming it, the closest choice and every valid one:
    ``--set anx:...: unknown variant 'anx' (did you mean 'anc'?); valid: anc, pid``."""
    if name in choices:
        return name
    raise ConfigError(f"{source}: unknown {what} {name!r}{did_you_mean(name, choices)}; "
                      f"valid: {', '.join(choices)}")


@dataclass(frozen=True)
class SetPrefix:
    """One family of ``--set`` keys: its prefix (``"ctl."``, ``"plant."``, ``""`` for the
    unprefixed keys), what it sets (``"controller parameter"``), an example, and its valid
    keys after the prefix. ``keys=None`` accepts any key (checked later by the command);
    for the unprefixed family only a key's first part is checked against ``keys`` (the
    scenario's loader checks the rest: ``push.0.peak``)."""

    prefix: str
    what: str
    example: str
    keys: tuple[str, ...] | None = None


def check_set_keys(overrides: Mapping[str, Any], prefixes: Sequence[SetPrefix],
                   source: str = "--set", target: str = "") -> None:
    """Refuse every ``--set`` key that names nothing: the one rule of every command.

    A key is matched to the first of ``prefixes`` it starts with; a key after that prefix
    that is not one of its ``keys``, or a key of no prefix, is a one-line
    :class:`ConfigError` (exit 2) naming the key, the closest valid key ("did you mean",
    ``difflib``) and the valid prefixes. A key that is valid with a prefix it lacks
    (``attitude.k1`` for ``ctl.attitude.k1``) is told so with an example. A typo must
    never be ignored: a mistyped key would otherwise set nothing, silently. ``target``
    is the ``TARGET:`` a command put before the key (``scorpio check``), shown with it.
    """
    t = f"{target}:" if target else ""
    families = ", ".join(f"{p.prefix}KEY (e.g. {p.example})" if p.prefix
                         else f"{p.what} (e.g. {p.example})" for p in prefixes)
    full = [p.prefix + k for p in prefixes for k in (p.keys or ())]
    for key in overrides:
        fam = next((p for p in prefixes if p.prefix and key.startswith(p.prefix)), None)
        if fam is None:
            fam = next((p for p in prefixes if not p.prefix), None)
            head = key.split(".", 1)[0]
            if fam is not None and (fam.keys is None or head in fam.keys):
                continue
            lacking = [p for p in prefixes if p.prefix and p.keys and key in p.keys]
            if lacking:
                p = lacking[0]
                raise ConfigError(f"{source} {t}{key}: a {p.what} needs the prefix "
                                  f"{p.prefix!r}: {source} {t}{p.prefix}{key}=VALUE; keys are "
                                  f"{families}")
            raise ConfigError(f"{source} {t}{key}: unknown key{did_you_mean(key, full)}; keys "
                              f"are {families}")
        rest = key[len(fam.prefix):]
        if fam.keys is None or rest in fam.keys:
            continue
        raise ConfigError(f"{source} {t}{key}: unknown key {rest!r}, not a {fam.what}"
                          f"{did_you_mean(key, full)}; keys are {families}")
