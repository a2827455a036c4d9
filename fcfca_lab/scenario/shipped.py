"""The scenario and formation files that ship with the package.

The repository's ``scenarios/`` directory is the package data of ``fcfca_lab`` (the
package's ``data`` entry is a link to it; a wheel holds copies), so an installed
``fcfca`` finds them without a checkout: :func:`shipped_file` resolves a name such as
``"formations/companion_six_scaled.toml"`` inside the installed package, never
against the current directory or a repository root. A file that is not there raises
:class:`ShippedFileMissing`, naming the file and where it was looked for.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["ShippedFileMissing", "shipped_dir", "shipped_file", "shipped_files"]


class ShippedFileMissing(FileNotFoundError):
    """A shipped scenario or formation file is not in this installation."""


def shipped_dir() -> Path:
    """The directory of the shipped files (``scenarios/`` of the checkout, or the
    installed package's copy)."""
    return Path(str(resources.files("fcfca_lab") / "data"))


def shipped_file(name: str) -> Path:
    """Path of shipped file ``name`` (relative, e.g. ``"outfield_swap.toml"`` or
    ``"formations/outfield_swap.toml"``)."""
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"shipped file {name!r}: give a name relative to the shipped scenarios")
    base = shipped_dir()
    path = base / rel
    if not path.is_file():
        raise ShippedFileMissing(
            f"shipped file {name}: not found in {base} (this installation of fcfca-uav lacks its "
            "scenario files; reinstall it, or run from a checkout)")
    return path


def shipped_files() -> list[str]:
    """Names of every shipped ``.toml`` file, sorted."""
    base = shipped_dir()
    if not base.is_dir():
        return []
    return sorted(p.relative_to(base).as_posix() for p in base.rglob("*.toml"))
