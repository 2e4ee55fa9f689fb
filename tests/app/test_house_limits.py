"""The house's size limits (docs/design.md): no module of the four packages over 500 lines, no
class over 300, so that a change that grows one past them is split when it is made."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("swarm_ctl", "swarm_common", "sitl_sim", "transports")
MODULE_MAX, CLASS_MAX = 500, 300


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_no_module_or_class_is_over_the_house_limits():
    files = _sources()
    assert len(files) > 100  # premise: the packages were found
    over = []
    for path in files:
        text = path.read_text(encoding="utf-8")
        rel = path.relative_to(ROOT)
        if (n := len(text.splitlines())) > MODULE_MAX:
            over.append(f"{rel}: {n} lines (module limit {MODULE_MAX})")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                size = node.end_lineno - node.lineno + 1
                if size > CLASS_MAX:
                    over.append(f"{rel}:{node.lineno} class {node.name}: {size} lines")
    assert not over, "\n".join(over)
