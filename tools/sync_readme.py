"""Regenerate the config reference in docs/configuration.md from the code.

    python tools/sync_readme.py          # rewrite the block in docs/configuration.md
    python tools/sync_readme.py --check  # exit 1 if it is out of date (tests/test_readme.py)

The reference sits between ``<!-- CONFIG-REFERENCE:BEGIN -->`` and ``<!-- CONFIG-REFERENCE:END -->``
and is :func:`cvsi_can.config.reference_markdown`: every key with its default, unit and
meaning, from the field metadata in ``cvsi_can/params.py``.  (The script kept its name from
the days the reference lived in the README; the README links to the page.)
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGURATION = ROOT / "docs" / "configuration.md"
BLOCK = "CONFIG-REFERENCE"


def render_block(text: str, name: str, content: str, where: Path = CONFIGURATION) -> str:
    """``text`` with the block ``name`` replaced by ``content``; SystemExit naming ``where`` without markers."""
    begin, end = f"<!-- {name}:BEGIN -->", f"<!-- {name}:END -->"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{where}: markers {begin} ... {end} not found")
    body = content if content.endswith("\n") else content + "\n"
    return pattern.sub(lambda _: f"{begin}\n{body}{end}", text)


def main(argv: list[str] | None = None) -> int:
    from cvsi_can.config import reference_markdown

    args = sys.argv[1:] if argv is None else argv
    text = CONFIGURATION.read_text(encoding="utf-8")
    new = render_block(text, BLOCK, reference_markdown())
    if "--check" in args:
        if new != text:
            where = CONFIGURATION.relative_to(ROOT)
            print(f"{where}: config reference is out of date: run python tools/sync_readme.py",
                  file=sys.stderr)
            return 1
        return 0
    CONFIGURATION.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
