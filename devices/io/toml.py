"""The one TOML writer: plain tables of numbers, strings, booleans and lists (session.toml, configs).

Reading is `tomllib`'s job; this writes only what graspmap stores, and escapes every string and key
so that `tomllib.loads(to_toml(t)) == t` for any text.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_string(s: str) -> str:
    """`s` as a TOML basic string: quotes, backslashes and every control character escaped."""
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def toml_key(k: Any) -> str:
    """A key as written: bare when it can be, else a quoted string."""
    k = str(k)
    return k if _BARE_KEY.fullmatch(k) else toml_string(k)


def toml_value(v: Any) -> str:
    """One value: bool, integer, float (nan and inf too), string, or a list of those.

    numpy scalars and arrays count as their Python equivalents; anything else raises TypeError.
    """
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, Sequence | np.ndarray):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} ({type(v).__name__}) as TOML, expected a number, string or list")


def _table(name: str, table: Mapping[str, Any]) -> list[str]:
    lines = [f"[{name}]"]
    subs: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in table.items():
        if v is None:
            continue  # TOML has no null: a missing key is how an unset value reads back
        if isinstance(v, Mapping):
            subs.append((f"{name}.{toml_key(k)}", v))
        else:
            lines.append(f"{toml_key(k)} = {toml_value(v)}")
    lines.append("")
    for sub_name, sub in subs:
        lines += _table(sub_name, sub)
    return lines


def to_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """TOML text of `{table name: {key: value or sub-table}}`; None values are left out.

    Sub-tables nest to any depth (`[session.decoder]`); keys are quoted when they are not bare.
    """
    lines: list[str] = []
    for name, table in tables.items():
        lines += _table(toml_key(name), table)
    return "\n".join(lines)
