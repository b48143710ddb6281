"""Writing a cell file: another cell file's text with some of its values replaced, its comments kept."""

from __future__ import annotations

import re

from dualarm_sim.errors import ConfigError

_TABLE = re.compile(r"^\s*\[([^\]]+)\]\s*(#.*)?$")
_KEY = re.compile(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)([^#]*?)(\s*#.*)?$")


def _value(v: object) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def with_values(text: str, changes: dict[str, dict[str, object]], source: str = "the cell file") -> str:
    """`text` (a cell file) with each `changes[table][key]` written in place of the value there.

    ConfigError when a table or key to change is not in the text (a cell file of another layout)."""
    pending = {(t, k) for t, keys in changes.items() for k in keys}
    table, out = "", []
    for line in text.splitlines():
        header = _TABLE.match(line)
        if header:
            table = header.group(1).strip()
        else:
            m = _KEY.match(line)
            if m and (table, m.group(2)) in pending:
                indent, key, eq, old, comment = m.groups()
                new = _value(changes[table][key])
                # Keep a trailing comment where it stood: the value's old width padded, when the new one fits.
                pad = " " * max(len(old) - len(new), 1) if comment else ""
                line = f"{indent}{key}{eq}{new}{pad}{(comment or '').lstrip()}"
                pending.discard((table, key))
        out.append(line)
    if pending:
        missing = ", ".join(f"[{t}] {k}" for t, k in sorted(pending))
        raise ConfigError(f"{source} has no {missing} to write the identified values to")
    return "\n".join(out) + "\n"
