"""Regenerate the generated blocks of README.md.

    python tools/sync_readme.py          # rewrite the config reference in README.md
    python tools/sync_readme.py --check  # exit 1 if it is out of date (tests/test_readme.py)

A block sits between ``<!-- NAME:BEGIN -->`` and ``<!-- NAME:END -->``; other scripts
(docs/make_figures.py, benchmarks/accuracy.py) fill their own blocks with
:func:`replace_block`.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def render_block(text: str, name: str, content: str) -> str:
    begin, end = f"<!-- {name}:BEGIN -->", f"<!-- {name}:END -->"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{README}: markers {begin} ... {end} not found")
    body = content if content.endswith("\n") else content + "\n"
    return pattern.sub(lambda _: f"{begin}\n{body}{end}", text)


def replace_block(name: str, content: str, readme: Path = README) -> None:
    text = readme.read_text(encoding="utf-8")
    readme.write_text(render_block(text, name, content), encoding="utf-8")


def main() -> int:
    from cvsi_can.config import reference_markdown

    text = README.read_text(encoding="utf-8")
    new = render_block(text, "CONFIG-REFERENCE", reference_markdown())
    if "--check" in sys.argv:
        if new != text:
            print("README.md config reference is out of date: run python tools/sync_readme.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
