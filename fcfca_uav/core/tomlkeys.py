"""Where a key sits in a TOML text: dotted paths (``vehicle[2].limits.max_speed_mps``)
mapped to 1-based line numbers, so that every loader error can name its line.

Shared by every TOML loader of the project (formation files, scenario files,
companion configuration). It understands what they use: ``[table]``, ``[a.b]``, ``[[array]]`` (and
``[array.sub]`` after it, which belongs to the last array element), ``key = value``
lines and one level of inline tables (``limits = { max_speed_mps = 35.0 }``).
"""

from __future__ import annotations

import re
import tomllib

from .errors import ParameterError

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\" ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=\s*(.*)$")
_INLINE_KEY = re.compile(r"([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")


def key_lines(text: str) -> dict[str, int]:
    """Map every dotted key path (and every table header path) to its line."""
    out: dict[str, int] = {}
    counts: dict[str, int] = {}
    prefix = ""
    for no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        h = _HEADER.match(line)
        if h and not _KEY.match(line):
            name = h.group(2).replace('"', "").strip()
            parts = name.split(".")
            if h.group(1) == "[[":
                idx = counts.get(name, -1) + 1
                counts[name] = idx
                prefix = f"{name}[{idx}]"
            else:
                head = parts[0]
                if head in counts:          # [vehicle.limits] after [[vehicle]]
                    prefix = f"{head}[{counts[head]}]" + "".join(f".{p}" for p in parts[1:])
                else:
                    prefix = name
            out.setdefault(prefix, no)
            continue
        k = _KEY.match(line)
        if k:
            key = k.group(1).strip('"')
            path = f"{prefix}.{key}" if prefix else key
            out.setdefault(path, no)
            rest = k.group(2)
            if rest.lstrip().startswith("{"):
                for sub in _INLINE_KEY.findall(rest):
                    out.setdefault(f"{path}.{sub.strip(chr(34))}", no)
    return out


def line_of(lines: dict[str, int], path: str) -> int | None:
    """Line of ``path`` or of its nearest enclosing table that has one."""
    p = path
    while p:
        if p in lines:
            return lines[p]
        cut = max(p.rfind("."), p.rfind("["))
        if cut <= 0:
            break
        p = p[:cut]
    return lines.get(p)


def loads(text: str, source: str) -> dict:
    """``tomllib.loads`` whose syntax errors become a ParameterError naming the line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ParameterError(source, f"not valid TOML: {exc}", int(m.group(1)) if m else None) from None
