"""Config errors name the file and the key's dotted path (issue 2, docs/method.md §7)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cvsi_can.config import ConfigError, load_config, profile_names


def write(tmp_path: Path, text: str, name: str = "user.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def error_of(path: Path | None, profile: str | None = None) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path, profile)
    return info.value


def test_defaults_and_profiles_load() -> None:
    cfg = load_config(None, None)
    assert cfg.profile == "default"
    assert cfg.vehicle.mass == 1720.0
    assert cfg.classifier.reference == "dynamic"
    for name in profile_names():
        assert load_config(None, name).profile == name


def test_user_overrides(tmp_path: Path) -> None:
    p = write(tmp_path, "[classifier]\nv_min = 3.5\nunstable_dwell = 0.08\n[vehicle]\nmass = 1500\n")
    cfg = load_config(p)
    assert cfg.classifier.v_min == 3.5
    assert cfg.classifier.unstable_dwell == 0.08
    assert cfg.vehicle.mass == 1500.0  # an integer is accepted for a float
    assert cfg.vehicle.yaw_inertia == 2275.0  # untouched keys keep the profile's value


@pytest.mark.parametrize(
    ("text", "key", "fragment"),
    [
        ("[classifier]\nv_mni = 2.0\n", "classifier.v_mni", "unknown key"),
        ("[classifier]\nv_min = \"fast\"\n", "classifier.v_min", "expected a number"),
        ("[classifier]\nv_min = true\n", "classifier.v_min", "expected a number"),
        ("[classifier]\nneutral_band = 5.0\n", "classifier.neutral_band", "expected a value in"),
        ("[classifier]\nreference = \"magic\"\n", "classifier.reference", "expected one of"),
        ("[classifier]\nunstable_dwell = -0.1\n", "classifier.unstable_dwell", "expected a value in"),
        ("[estimator]\nyaw_rate_offset_steering_limit = 3.0\n", "estimator.yaw_rate_offset_steering_limit", "[0, 0.5]"),
        ("[estimator]\nspeed_method = \"median\"\n", "estimator.speed_method", "expected one of"),
        ("[vehicle]\nmass = -1.0\n", "vehicle.mass", "[200, 60000] kg"),
        ("[vehicle]\nmass = nan\n", "vehicle.mass", "finite"),
        ("[loop]\nrate = 1e6\n", "loop.rate", "expected a value in"),
        ("[vehicle.mass]\nx = 1\n", "vehicle.mass", "expected a number"),
        ("classifier = 3\n", "classifier", "expected a table"),
        ("[signals.yaw_rate]\nunit = \"furlong/s\"\n", "signals.yaw_rate.unit", "expected one of"),
        ("[signals.yaw_rate]\nmesage = \"X\"\n", "signals.yaw_rate.mesage", "unknown key"),
        ("[nonsense]\na = 1\n", "nonsense", "unknown key"),
    ],
)
def test_errors_name_file_and_key(tmp_path: Path, text: str, key: str, fragment: str) -> None:
    p = write(tmp_path, text)
    err = error_of(p)
    assert err.key == key
    assert str(p) in str(err)
    assert key in str(err)
    assert fragment in str(err)


def test_value_is_quoted_in_the_message(tmp_path: Path) -> None:
    err = error_of(write(tmp_path, "[classifier]\nexcitation_floor = 7.5\n"))
    assert "7.5" in str(err) and "rad/s" in str(err)


def test_unknown_profile(tmp_path: Path) -> None:
    err = error_of(None, "no-such-car")
    assert err.key == "profile"
    assert "no-such-car" in str(err) and "default" in str(err)
    p = write(tmp_path, 'profile = "no-such-car"\n')
    err = error_of(p)
    assert err.key == "profile" and "no-such-car" in str(err)


def test_bad_toml_names_the_file(tmp_path: Path) -> None:
    p = write(tmp_path, "[classifier\nv_min = 2\n")
    err = error_of(p)
    assert str(p) in str(err)
    assert "TOML" in str(err)


def test_missing_file(tmp_path: Path) -> None:
    err = error_of(tmp_path / "absent.toml")
    assert "absent.toml" in str(err)


def test_shipped_directories_are_importlib_resources_ones() -> None:
    """config finds the shipped profiles and DBCs without importlib.resources (start-up,
    docs/performance.md): the same directories and the same names as it gives."""
    from importlib import resources

    from cvsi_can import config

    package = Path(str(resources.files("cvsi_can")))
    assert config.shipped_dbc_dir() == package / "dbc"
    assert config._profiles_dir() == package / "profiles"
    assert profile_names() == sorted(p.stem for p in (package / "profiles").glob("*.toml"))


def test_a_profile_alone_and_with_an_empty_user_file_load_the_same(tmp_path: Path) -> None:
    """Without user keys the profile's Config is the merged one (built once)."""
    for name in profile_names():
        alone = load_config(None, name)
        empty = load_config(write(tmp_path, "# nothing\n"), name)
        assert alone == empty.replace(files=alone.files)
        assert repr(alone) == repr(empty.replace(files=alone.files))


def _parsed_tables(cache: Path) -> list[Path]:
    return sorted((cache / "cvsi-can").glob("*.toml.json"))


def test_parsed_tables_are_cached_beside_the_plans_and_equal_tomllibs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A replay writes each TOML file's parsed table (the next start needs no tomllib): the
    cached table is tomllib's, and a config loaded from it is the same."""
    import hashlib
    import json
    import tomllib

    from cvsi_can import config

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("CVSI_CAN_NO_PLAN_CACHE", raising=False)
    user = write(tmp_path, '[classifier]\nv_min = 3.5\n[estimator]\nsource = "yaw_rate"\n')
    parsed = {name: load_config(user, name) for name in profile_names()}
    assert _parsed_tables(tmp_path / "cache") == []  # only a process that asked writes them
    monkeypatch.setattr(config, "_store_tables", True)
    for name in profile_names():
        assert repr(load_config(user, name)) == repr(parsed[name])
    sources = [user, *(config.profile_path(n) for n in profile_names())]
    tables = {hashlib.sha256(p.read_bytes()).hexdigest(): tomllib.loads(p.read_text("utf-8")) for p in sources}
    assert [t.name for t in _parsed_tables(tmp_path / "cache")] == sorted(f"{h}.toml.json" for h in tables)
    for digest, table in tables.items():
        assert json.loads((tmp_path / "cache" / "cvsi-can" / f"{digest}.toml.json").read_text("utf-8")) == table
    monkeypatch.setattr(config, "_store_tables", False)
    for name in profile_names():  # read back from the cache
        assert repr(load_config(user, name)) == repr(parsed[name])
    user.write_text("[classifier]\nv_min = 4.0\n", encoding="utf-8")  # edited: parsed again
    assert load_config(user, "default").classifier.v_min == 4.0


def test_a_parsed_table_json_cannot_give_back_is_not_cached_and_a_bad_one_is_parsed_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hashlib

    from cvsi_can import config

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("CVSI_CAN_NO_PLAN_CACHE", raising=False)
    monkeypatch.setattr(config, "_store_tables", True)

    def table_of(p: Path) -> Path:
        return tmp_path / "cache" / "cvsi-can" / f"{hashlib.sha256(p.read_bytes()).hexdigest()}.toml.json"

    dated = write(tmp_path, "description = 2024-01-01\n")
    assert error_of(dated).key == "description"  # a date is not a string: the same error, not cached
    assert table_of(config.profile_path("default")).is_file() and not table_of(dated).exists()
    user = write(tmp_path, "[vehicle]\nmass = 1500\n", "ok.toml")
    assert load_config(user).vehicle.mass == 1500.0
    table = table_of(user)
    for junk in ("{not json", "[1, 2]", '{"vehicle": {"mass": 1600}}'):
        table.write_text(junk, encoding="utf-8")
        mass = load_config(user).vehicle.mass
        # a cache file is trusted as the plans are (the user's own cache directory); one that
        # is not a table is parsed again
        assert mass == (1600.0 if junk.startswith('{"') else 1500.0)
    table.unlink()
    os.mkfifo(table)  # never opened blocking: parsed again
    assert load_config(user).vehicle.mass == 1500.0
