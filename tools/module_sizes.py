"""Modules over 500 lines and classes over 250 lines in cvsi_can/ (issue 17's size goal).

    python tools/module_sizes.py            # a Markdown table, largest first
    python tools/module_sizes.py --limit 400 --class-limit 200

Lines are physical lines of the file (or of the class, decorators included), as an editor
counts them; docs/ARCHITECTURE.md says why each one over the limit is as it is.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "cvsi_can"


def oversized(limit: int, class_limit: int) -> list[tuple[str, str, int]]:
    """(kind, where, lines) of every module over ``limit`` and class over ``class_limit`` lines."""
    rows: list[tuple[str, str, int]] = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        name = path.relative_to(ROOT).as_posix()
        lines = text.count("\n") + (0 if text.endswith("\n") or not text else 1)
        if lines > limit:
            rows.append(("module", name, lines))
        for node in ast.walk(ast.parse(text, filename=name)):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                size = node.end_lineno - first + 1
                if size > class_limit:
                    rows.append(("class", f"{name}:{node.lineno} {node.name}", size))
    return sorted(rows, key=lambda r: (r[0] != "module", -r[2]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--limit", type=int, default=500, help="module size limit in lines (default 500)")
    ap.add_argument("--class-limit", type=int, default=250, help="class size limit in lines (default 250)")
    args = ap.parse_args(argv)
    rows = oversized(args.limit, args.class_limit)
    print("| what | where | lines |\n|---|---|---:|")
    for kind, where, lines in rows:
        print(f"| {kind} | `{where}` | {lines} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
