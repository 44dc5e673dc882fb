"""docs/ARCHITECTURE.md's module map names every module of the package.

A newcomer finds a module through the map; a module added without a line there is invisible.
Top-level modules and ``io/`` modules are entries of their own (``  name.py  what it does``);
a subpackage (``sim/``, ``calibrate/``, ...) is one entry whose text names each of its modules.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "cvsi_can"
ARCHITECTURE = ROOT / "docs" / "ARCHITECTURE.md"

# an entry of the map: two spaces, a path (``core.py``, ``io/dbc.py``, ``sim/``), then its text
ENTRY = re.compile(r"^  (\S+)(.*)$")


def module_map(text: str) -> dict[str, str]:
    """The first fenced block that starts with ``cvsi_can/``: entry path -> its text."""
    block = re.search(r"^```\ncvsi_can/\n(.*?)^```", text, re.S | re.M)
    assert block, "docs/ARCHITECTURE.md has no module map (a fenced block starting with 'cvsi_can/')"
    entries: dict[str, str] = {}
    current = None
    for line in block.group(1).splitlines():
        m = ENTRY.match(line)
        if m:
            current = m.group(1)
            entries[current] = m.group(2)
        elif current is not None:  # a continuation line (indented further)
            entries[current] += " " + line.strip()
    return entries


def unmapped(entries: dict[str, str], modules: list[str]) -> list[str]:
    """The modules (paths relative to the package) the map does not name."""
    missing = []
    for rel in modules:
        if rel in entries:
            continue
        package, _, name = rel.rpartition("/")
        stem = name.removesuffix(".py")
        text = entries.get(f"{package}/", "") if package else ""
        # a subpackage entry names its modules by stem ("windows", "grip_drop") or by file name
        if rel not in text and not re.search(rf"(?<![\w/]){re.escape(stem)}(?:\.py)?(?![\w])", text):
            missing.append(rel)
    return missing


def package_modules() -> list[str]:
    mods = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name in ("__init__.py", "__main__.py"):
            continue
        mods.append(path.relative_to(PACKAGE).as_posix())
    return mods


def test_every_module_is_in_the_module_map() -> None:
    entries = module_map(ARCHITECTURE.read_text(encoding="utf-8"))
    missing = unmapped(entries, package_modules())
    assert not missing, f"docs/ARCHITECTURE.md's module map does not name: {', '.join(missing)}"


def test_the_check_finds_a_missing_module() -> None:
    text = "```\ncvsi_can/\n  core.py   the step\n  sim/      vehicle, tyres,\n            truth\n```\n"
    entries = module_map(text)
    assert entries["sim/"].split() == ["vehicle,", "tyres,", "truth"]
    assert unmapped(entries, ["core.py", "sim/truth.py", "sim/tyres.py"]) == []
    # not named: a new top-level module, a subpackage module, an io/ module without its own entry
    assert unmapped(entries, ["learner.py", "sim/grip_drop.py", "io/diag.py"]) == [
        "learner.py",
        "sim/grip_drop.py",
        "io/diag.py",
    ]
    # a stem inside another word or path does not count ("drive" is not in "grip_drive_x"); its path does
    assert unmapped({"sim/": " grip_drive_x plot/drive"}, ["sim/drive.py"]) == ["sim/drive.py"]
    assert unmapped({"sim/": " (see sim/drive.py)"}, ["sim/drive.py"]) == []


def test_one_quantity_to_group_map() -> None:
    """params.QUANTITY_GROUP is the one map; the status-bit groups and the Encoder's bits agree with it."""
    from cvsi_can.io.dbc import Encoder
    from cvsi_can.params import QUANTITIES, QUANTITY_GROUP, STATUS_BIT_SUFFIX, UNITS, group_of
    from cvsi_can.types import INPUT_GROUPS

    assert tuple(dict.fromkeys(QUANTITY_GROUP.values())) == INPUT_GROUPS
    assert set(UNITS) == set(INPUT_GROUPS) == set(STATUS_BIT_SUFFIX)
    # the Encoder's copy (kept in its class, owned by the kernel work) must not drift
    assert Encoder._GROUP_SIGNAL == STATUS_BIT_SUFFIX
    assert [group_of(q) for q in QUANTITIES] == [
        "steering_wheel_angle",
        *["wheel_speed"] * 4,
        "yaw_rate",
        "lateral_accel",
    ]
    assert group_of("wheel_speed") == "wheel_speed"
    # the config check's unit names (params.UNITS) are the decoder's (io.dbc.UNIT_FACTORS), in order
    from cvsi_can.io.dbc import UNIT_FACTORS

    assert {g: tuple(f) for g, f in UNIT_FACTORS.items()} == UNITS
    with pytest.raises(ValueError, match="unknown input quantity 'wheel_speed_front'"):
        group_of("wheel_speed_front")


def test_no_module_spells_the_grouping_again() -> None:
    """The wheel-speed grouping written out anywhere but params.py is a second definition."""
    copies = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "params.py":
            continue
        text = path.read_text(encoding="utf-8")
        if re.search(r"startswith\(\s*[\"']wheel_speed", text):
            copies.append(path.relative_to(ROOT).as_posix())
    assert not copies, f"quantity -> group written again (use params.group_of): {', '.join(copies)}"
