"""The README and docs/ hold together: size, links, generated parts, the commands they show.

Each test reads the page as a user would and checks what it promises against the repository:
a link that points nowhere, a stale config reference, a README test command CI does not run,
a Python example that does not print what the README says, a DBC path only the repo root knows.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest

from cvsi_can.cli import main

ROOT = Path(__file__).resolve().parents[1]
README_PATH = ROOT / "README.md"
README = README_PATH.read_text(encoding="utf-8")
PAGES = [README_PATH, *sorted((ROOT / "docs").glob("*.md"))]

README_LIMIT = 12 * 1024  # bytes (issue 17: one screen's depth; manuals live in docs/)

# [text](target) and ![alt](target); a target ends at whitespace or ')'.  Code spans and
# fenced blocks are removed first: `a[i](x)` in code is not a link.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")


def links(text: str) -> list[str]:
    text = CODE_SPAN.sub("", FENCE.sub("", text))
    return LINK.findall(text)


def anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = CODE_SPAN.sub(lambda m: m.group(0)[1:-1], heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return {anchor(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.M)}


def test_readme_is_at_most_12_kb() -> None:
    size = len(README.encode("utf-8"))
    assert size <= README_LIMIT, f"README.md is {size} bytes; move manuals into docs/ (limit {README_LIMIT})"


def test_anchor_rule_matches_github() -> None:
    # the rule the link check relies on, on headings of this repository's own kind
    assert anchor("7. External contracts") == "7-external-contracts"
    assert anchor("4. Decision logic (paper Table 2, docs/method.md §6) and its guards") == (
        "4-decision-logic-paper-table-2-docsmethodmd-6-and-its-guards"
    )
    assert anchor("Live on one machine (`udp_multicast`)") == "live-on-one-machine-udp_multicast"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_resolves(page: Path) -> None:
    """Every relative link of README.md and docs/*.md names a file (and heading) in the repo."""
    broken = []
    for target in links(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path_part, _, fragment = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
            continue
        try:
            dest.relative_to(ROOT)
        except ValueError:
            broken.append(f"{target}: outside the repository")
            continue
        if fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            broken.append(f"{target}: no heading #{fragment} in {dest.relative_to(ROOT)}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_link_checker_finds_a_broken_link(tmp_path: Path) -> None:
    # the checker above must see links in prose and skip code: guard against a regex that matches nothing
    text = "See [a](docs/a.md), ![b](b.png) and `[c](not-a-link)`.\n```\n[d](code)\n```\n"
    assert links(text) == ["docs/a.md", "b.png"]


def test_config_reference_is_current() -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "sync_readme.py"), "--check"], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    text = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    reference = text.split("<!-- CONFIG-REFERENCE:BEGIN -->", 1)[1]
    # a row per key, from the code: the table is not empty and names the keys users set most
    for key in ("vehicle.mass", "signals.<quantity>.sign", "classifier.neutral_band", "loop.rate"):
        assert f"| `{key}` |" in reference
    # a literal | in a cell (|δst| etc.) is escaped, not turned into '/' (issue 17)
    assert "/steering wheel angle/" not in reference and "\\|steering wheel angle\\|" in reference


def test_ci_runs_the_readme_test_command() -> None:
    setup = README.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```sh\n(.*?)\n```", setup, re.S)
    assert len(commands) == 2, commands
    assert commands[0].strip().endswith("cvsi-can bench --scenario all")
    test_command = commands[1].strip()
    assert test_command == "python -m pytest"
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()
    assert ci[-1].strip() == test_command


def test_python_api_example_prints_what_the_readme_says() -> None:
    section = README.split("## Python API", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 10
    promised = re.findall(r"prints `([^`]+)` and `([^`]+)`", section)
    assert promised, "the section says what the example prints"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == list(promised[0])


# Files allowed to say "SPEC" (none: every citation points at docs/method.md).
PENDING_SPEC_CITATIONS: set[str] = set()


def test_nothing_cites_a_spec_outside_the_repository() -> None:
    """Code, tests and docs cite docs/method.md; a "SPEC §N" points at a file a clone does not have."""
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode == 0 and listed.stdout:
        files = listed.stdout.split()
    else:  # an unpacked sdist or archive: every file but build output and environments
        skip = {".git", "build", "dist", ".venv", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache"}
        files = [
            p.relative_to(ROOT).as_posix()
            for p in ROOT.rglob("*")
            if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts) and ".egg-info" not in str(p)
        ]
    this = Path(__file__).resolve().relative_to(ROOT).as_posix()
    cited = []
    for name in files:
        path = ROOT / name
        if name == this or name in PENDING_SPEC_CITATIONS or path.suffix not in {".py", ".md", ".toml", ".dbc", ""}:
            continue
        if not path.is_file():
            continue
        for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if re.search(r"\bSPEC\b", line):
                cited.append(f"{name}:{lineno}")
    assert not cited, "cite docs/method.md instead: " + ", ".join(cited)


def test_dbc_command_prints_a_loadable_path_from_any_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`python -m cantools decode "$(cvsi-can dbc)"` works outside the repo root (issue 17 item 3)."""
    monkeypatch.chdir(tmp_path)
    assert main(["dbc"]) == 0
    (out,) = capsys.readouterr().out.splitlines()
    assert Path(out).is_absolute()
    db: Any = cantools.database.load_file(out)
    status = db.get_message_by_name("CVSI_Status")
    assert status.frame_id == 0x3E0 and status.length == 8

    assert main(["dbc", "--profile", "toyota-rav4", "--inputs"]) == 0
    (rav4,) = capsys.readouterr().out.splitlines()
    assert Path(rav4).name == "toyota_rav4.dbc"
    rav4_db: Any = cantools.database.load_file(rav4)
    assert rav4_db.get_message_by_name("KINEMATICS").frame_id == 0x24

    assert main(["dbc", "--profile", "toyota-rav4", "--all"]) == 0
    assert capsys.readouterr().out.splitlines() == [out, rav4]

    with pytest.raises(SystemExit) as exit_:
        main(["dbc", "--profile", "no-such-car"])
    assert exit_.value.code == 2
    assert "unknown profile 'no-such-car'" in capsys.readouterr().err
