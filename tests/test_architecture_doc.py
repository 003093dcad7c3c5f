"""docs/architecture.md names every module of the server: a new module gets its line there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"


def test_the_layout_names_every_server_module() -> None:
    named = set(re.findall(r"`([A-Za-z_]+\.py)`", DOC.read_text()))
    modules = sorted(
        path.relative_to(ROOT).as_posix()
        for path in (ROOT / "server").rglob("*.py")
        if path.name != "__init__.py"
    )
    missing = [module for module in modules if Path(module).name not in named]
    assert not missing, f"docs/architecture.md, 'Layout', does not name {missing}"
