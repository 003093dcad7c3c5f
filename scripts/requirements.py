"""Print the requirements of the package and some of its extras, one a line, from
pyproject.toml alone (standard library only): the Dockerfile installs them in a layer of
their own, before the source is copied, so that a change of the source reuses it.

    python scripts/requirements.py [--pyproject FILE] EXTRA ...

An extra that names the package's own extras (`pandr[collect,server]`) is expanded.
"""

from __future__ import annotations

import argparse
import re
import tomllib
from pathlib import Path

SELF_REFERENCE = re.compile(r"^(?P<name>[A-Za-z0-9_.-]+)\[(?P<extras>[^\]]+)\]$")


def requirements(project: dict, extras: list[str]) -> list[str]:
    """The base dependencies, then each extra's, in order, each line once."""
    lines = list(project["dependencies"])
    for extra in extras:
        lines += _extra(project, extra)
    return list(dict.fromkeys(lines))


def _extra(project: dict, extra: str) -> list[str]:
    groups = project["optional-dependencies"]
    if extra not in groups:
        raise SystemExit(f"requirements: unknown extra {extra!r} (known: {', '.join(groups)})")
    lines = []
    for line in groups[extra]:
        own = SELF_REFERENCE.match(line)
        if own and own["name"] == project["name"]:
            for name in own["extras"].split(","):
                lines += _extra(project, name.strip())
        else:
            lines.append(line)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pyproject", type=Path, default=Path("pyproject.toml"))
    parser.add_argument("extras", nargs="*")
    args = parser.parse_args()
    project = tomllib.loads(args.pyproject.read_text())["project"]
    print("\n".join(requirements(project, args.extras)))


if __name__ == "__main__":
    main()
