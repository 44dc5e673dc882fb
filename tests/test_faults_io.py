"""Fault matrix, I/O half (docs/hardening.md): outputs that never destroy anything, inputs that
fail with one clear line, config and DBC paths that never hang or leak.  Test names carry the
defect number (F1 ... F17) of the adversarial run they pin.

Runs as root in CI: device nodes are made with ``os.mknod`` inside ``tmp_path`` (never the real
``/dev`` entries), and nothing here writes to the process's own stdout device.
"""

from __future__ import annotations

import base64
import errno
import gzip
import os
import re
import stat
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import cantools
import pytest

from cvsi_can.cli import main
from cvsi_can.config import MAX_DBC_BYTES, ConfigError, load_config
from cvsi_can.io import candump
from cvsi_can.io.dbc import load_dbc
from cvsi_can.io.diag import DIAG_EVERY
from cvsi_can.replay import ReplayOptions, replay_file

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
CVSI_DBC = ROOT / "dbc" / "cvsi.dbc"
PROFILE = ["--profile", "toyota-rav4"]
IS_ROOT = os.geteuid() == 0


@pytest.fixture(scope="module")
def rav4_head(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 3000 lines (3.3 s) of the shipped RAV4 recording."""
    path = tmp_path_factory.mktemp("rav4") / "head.log"
    with RAV4.open("rb") as fh:
        path.write_bytes(b"".join(fh.readline() for _ in range(3000)))
    return path


@pytest.fixture(scope="module")
def reference(rav4_head: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, bytes]:
    """-o and --csv of the head written to plain new files: what every other destination must get."""
    d = tmp_path_factory.mktemp("ref")
    assert main(["replay", str(rav4_head), *PROFILE, "-o", str(d / "o.log"), "--csv", str(d / "o.csv")]) == 0
    return (d / "o.log").read_bytes(), (d / "o.csv").read_bytes()


def _replay(*args: str) -> int:
    return main(["replay", *args, *PROFILE])


def _no_part_files(directory: Path) -> None:
    assert [p.name for p in directory.iterdir() if p.name.endswith(".part")] == []


def _mkchar(path: Path, major: int, minor: int) -> Path:
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(major, minor))
    return path


needs_root = pytest.mark.skipif(not IS_ROOT, reason="mknod of a character device needs root")


# --------------------------------------------------------------------------- F1: outputs never destroyed


@needs_root
def test_f1_output_to_a_character_device_writes_to_it_and_keeps_it(rav4_head: Path, tmp_path: Path) -> None:
    """`-o /dev/null` (a copy of the node in tmp_path) as root used to replace the device by a file."""
    null = _mkchar(tmp_path / "null", 1, 3)
    assert _replay(str(rav4_head), "-o", str(null), "--csv", str(null.with_name("x.csv"))) == 0
    assert stat.S_ISCHR(null.lstat().st_mode) and null.lstat().st_rdev == os.makedev(1, 3)
    _no_part_files(tmp_path)


@needs_root
def test_f1_output_symlink_to_a_device_keeps_link_and_device(rav4_head: Path, tmp_path: Path) -> None:
    null = _mkchar(tmp_path / "null", 1, 3)
    link = tmp_path / "out.log"
    link.symlink_to(null)
    assert _replay(str(rav4_head), "-o", str(link)) == 0
    assert link.is_symlink() and os.readlink(link) == str(null)
    assert stat.S_ISCHR(null.lstat().st_mode)


def test_f1_output_symlink_to_a_file_replaces_the_target_keeping_link_and_mode(
    rav4_head: Path, tmp_path: Path, reference: tuple[bytes, bytes]
) -> None:
    target = tmp_path / "real" / "drive.cvsi.log"
    target.parent.mkdir()
    target.write_bytes(b"old contents\n")
    target.chmod(0o640)
    link = tmp_path / "latest.log"
    link.symlink_to(target)
    assert _replay(str(rav4_head), "-o", str(link)) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_bytes() == reference[0]
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    _no_part_files(target.parent)
    _no_part_files(tmp_path)


def test_f1_new_output_gets_the_umask_mode(rav4_head: Path, tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        assert _replay(str(rav4_head), "-o", str(tmp_path / "new.log")) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.log").stat().st_mode) == 0o640


def test_f1_fifo_output_is_streamed_not_replaced(
    rav4_head: Path, tmp_path: Path, reference: tuple[bytes, bytes]
) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    assert _replay(str(rav4_head), "-o", str(fifo)) == 0
    reader.join(60)
    assert got == [reference[0]]
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


def test_f1_stdin_to_stdout_pipeline_decodes_with_cantools(rav4_head: Path, reference: tuple[bytes, bytes]) -> None:
    """docs/method.md §7: `candump -L can0 | cvsi-can replay - -o - | python -m cantools decode ...`."""
    with rav4_head.open("rb") as stdin:
        r = subprocess.run(
            [sys.executable, "-m", "cvsi_can", "replay", "-", "-o", "-", *PROFILE],
            stdin=stdin,
            capture_output=True,
            check=False,
        )
    assert r.returncode == 0, r.stderr
    assert r.stdout == reference[0]
    assert b"<stdin>: 3000 frames" in r.stderr
    dec = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(CVSI_DBC)], input=r.stdout, capture_output=True, check=False
    )
    # every line decodes: one CVSI_Status per tick, a CVSI_Diag every DIAG_EVERY-th
    status, diag = dec.stdout.count(b"CVSI_Status("), dec.stdout.count(b"CVSI_Diag(")
    assert status + diag == r.stdout.count(b"\n") and status > 0 and diag == -(-status // DIAG_EVERY)


def test_f1_gzip_on_stdin_is_decompressed(rav4_head: Path, reference: tuple[bytes, bytes]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "cvsi_can", "replay", "-", "-o", "-", *PROFILE],
        input=gzip.compress(rav4_head.read_bytes()),
        capture_output=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == reference[0]


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link", "csv via symlink"])
def test_f1_output_that_is_the_input_is_refused_before_reading(
    rav4_head: Path, tmp_path: Path, how: str, capsys: pytest.CaptureFixture[str]
) -> None:
    inp = tmp_path / "in.log"
    inp.write_bytes(rav4_head.read_bytes())
    before = inp.read_bytes()
    out = tmp_path / "alias.log"
    if how == "same path":
        out = inp
    elif how == "hard link":
        os.link(inp, out)
    else:
        out.symlink_to(inp)
    opt = "--csv" if how.startswith("csv") else "-o"
    assert _replay(str(inp), opt, str(out)) == 2
    err = capsys.readouterr().err
    assert f"{out}: is the input {inp}" in err
    assert inp.read_bytes() == before
    _no_part_files(tmp_path)


# --------------------------------------------------------------------------- F2 / F12: failures name the output


@needs_root
def test_f2_full_device_names_the_output_and_commits_nothing(
    rav4_head: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """-o on a full "disk" (a copy of /dev/full) and --csv to a file: neither is committed."""
    full = _mkchar(tmp_path / "full", 1, 7)
    csv = tmp_path / "out.csv"
    assert _replay(str(rav4_head), "-o", str(full), "--csv", str(csv)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"cvsi-can replay: {full}: write failed: No space left on device"
    assert not csv.exists()
    assert stat.S_ISCHR(full.lstat().st_mode)
    _no_part_files(tmp_path)


def test_f2_disk_full_at_commit_leaves_old_outputs_and_no_part_file(
    rav4_head: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """ENOSPC when the CSV's temp file is fsynced: the log (fine on its own) must not be committed
    over the old one either — all outputs of a run, or none."""
    log, csv = tmp_path / "o.log", tmp_path / "o.csv"
    log.write_bytes(b"old log\n")
    csv.write_bytes(b"old csv\n")
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        if os.readlink(f"/proc/self/fd/{fd}").endswith(".part") and ".o.csv." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert _replay(str(rav4_head), "-o", str(log), "--csv", str(csv)) == 1
    monkeypatch.undo()
    assert log.read_bytes() == b"old log\n" and csv.read_bytes() == b"old csv\n"
    assert f"{csv}: write failed: No space left on device" in capsys.readouterr().err
    _no_part_files(tmp_path)


def test_f2_output_set_commits_all_or_none(tmp_path: Path) -> None:
    """The two-phase commit itself: a failure while preparing the second file renames neither."""
    from cvsi_can.io import outputs

    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("A0")
    s = outputs.OutputSet()
    s.open(a).write("A1")
    fb = s.open(b)
    fb.write("B1")
    fb.fh.close()  # the second file's flush now fails
    with pytest.raises((outputs.OutputError, ValueError)):
        s.commit()
    assert a.read_text() == "A0" and not b.exists()
    _no_part_files(tmp_path)


def test_f2_directory_as_output_is_refused_by_name(tmp_path: Path) -> None:
    from cvsi_can.io import outputs

    with pytest.raises(outputs.OutputError, match=rf"^{tmp_path}: is a directory"):
        outputs.write_atomic(tmp_path, "x")


def test_f12_fifo_input_is_read_not_called_missing(
    rav4_head: Path, tmp_path: Path, reference: tuple[bytes, bytes]
) -> None:
    fifo = tmp_path / "in.fifo"
    os.mkfifo(fifo)
    writer = threading.Thread(target=lambda: fifo.write_bytes(rav4_head.read_bytes()), daemon=True)
    writer.start()
    out = tmp_path / "o.log"
    assert _replay(str(fifo), "-o", str(out)) == 0
    writer.join(60)
    assert out.read_bytes() == reference[0]


def test_f12_dev_stdin_input_is_read(rav4_head: Path, tmp_path: Path, reference: tuple[bytes, bytes]) -> None:
    out = tmp_path / "o.log"
    with rav4_head.open("rb") as stdin:
        r = subprocess.run(
            [sys.executable, "-m", "cvsi_can", "replay", "/dev/stdin", "-o", str(out), *PROFILE],
            stdin=stdin,
            capture_output=True,
            check=False,
        )
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == reference[0]


# --------------------------------------------------------------------------- F16: no raw escapes


def test_f16_escape_sequence_in_the_interface_never_reaches_terminal_or_output(
    rav4_head: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = rav4_head.read_bytes().splitlines(keepends=True)
    evil = lines[0].replace(b" can0 ", b" \x1b[2J\x1b]0;pwned\x07can0 ")
    log = tmp_path / "evil\x1b[31m.log"
    log.write_bytes(evil + b"".join(lines[1:]))
    out = tmp_path / "o.log"
    assert _replay(str(log), "-o", str(out)) == 1  # the line is malformed: stop, naming FILE:LINE
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\x07" not in err
    assert "evil\\x1b[31m.log:1: expected an interface name" in err
    assert _replay(str(log), "-o", str(out), "--skip-bad", "--merge") == 0
    err = capsys.readouterr().err
    assert "\x1b" not in err and "skipped 1 malformed lines (interface 1)" in err
    assert b"\x1b" not in out.read_bytes() and b"\x07" not in out.read_bytes()


def test_f16_printable_escapes_every_control_character() -> None:
    from cvsi_can.io import outputs

    assert outputs.printable("a\x1b[2Jb\x07\x9b\n") == "a\\x1b[2Jb\\x07\\x9b\\n"
    assert outputs.printable("can0 ÄÖ") == "can0 ÄÖ"


# --------------------------------------------------------------------------- F3 / F8: compressed inputs


def _gz_of(path: Path, dest: Path) -> Path:
    dest.write_bytes(gzip.compress(path.read_bytes()))
    return dest


@pytest.mark.parametrize("per_frame", [False, True])
def test_f3_truncated_gz_is_one_line_naming_the_file(
    rav4_head: Path, tmp_path: Path, per_frame: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    gz = _gz_of(rav4_head, tmp_path / "cut.log.gz")
    gz.write_bytes(gz.read_bytes()[: gz.stat().st_size // 2])
    out = tmp_path / "o.log"
    assert _replay(str(gz), "-o", str(out), *(["--per-frame"] if per_frame else [])) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"cvsi-can replay: {gz}: truncated compressed file")
    assert not out.exists()
    _no_part_files(tmp_path)


def test_f3_corrupt_gz_is_one_line_naming_the_file(
    rav4_head: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(gzip.compress(rav4_head.read_bytes()))
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
    gz = tmp_path / "bad.log.gz"
    gz.write_bytes(bytes(data))
    assert _replay(str(gz)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    # the lines before the damage are read; the first garbage line (or the gzip check) stops it
    assert len(err) == 1 and err[0].startswith(f"cvsi-can replay: {gz}:") and "Traceback" not in err[0]
    not_gz = tmp_path / "plain.log.gz"
    not_gz.write_bytes(rav4_head.read_bytes())
    assert _replay(str(not_gz)) == 1
    assert f"{not_gz}: not a valid gzip file" in capsys.readouterr().err


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_f3_each_input_succeeds_or_fails_on_its_own(
    rav4_head: Path, tmp_path: Path, jobs: str, capsys: pytest.CaptureFixture[str], reference: tuple[bytes, bytes]
) -> None:
    bad = _gz_of(rav4_head, tmp_path / "bad.log.gz")
    bad.write_bytes(bad.read_bytes()[:200])
    good = tmp_path / "good.log"
    good.write_bytes(rav4_head.read_bytes())
    out = tmp_path / "out"
    assert _replay(str(bad), str(good), "-j", jobs, "-o", f"{out}/") == 1
    err = capsys.readouterr().err
    assert (out / "good.cvsi.log").read_bytes() == reference[0]
    assert not (out / "bad.cvsi.log").exists()
    assert "1 of 2 inputs failed" in err
    _no_part_files(out)


def test_f8_upper_case_gz_suffix_is_decompressed(
    rav4_head: Path, tmp_path: Path, reference: tuple[bytes, bytes]
) -> None:
    gz = _gz_of(rav4_head, tmp_path / "DRIVE.LOG.GZ")
    assert _replay(str(gz), "-o", str(tmp_path / "o.log")) == 0
    assert (tmp_path / "o.log").read_bytes() == reference[0]


# --------------------------------------------------------------------------- F5: other formats


@pytest.mark.parametrize("suffix", [".asc", ".csv", ".trc", ".blf", ".mf4", ".asc.gz", ".csv.gz"])
def test_f5_random_content_in_any_format_is_one_clear_line(
    tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / f"junk{suffix}"
    data = bytes((i * 97 + 13) % 256 for i in range(3000))
    path.write_bytes(gzip.compress(data) if suffix.endswith(".gz") else data)
    rc = _replay(str(path))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc in (1, 3), err  # an error, or "no usable data": never 0, never a traceback
    assert err[-1].startswith(f"cvsi-can replay: {path}") and "Traceback" not in "\n".join(err)


def test_f5_bad_base64_csv_names_the_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = base64.b64encode(bytes(8)).decode()
    path = tmp_path / "x.csv"
    path.write_text(
        f"timestamp,arbitration_id,extended,remote,error,dlc,data\n1.0,0x25,0,0,0,8,{good}\n1.01,0x25,0,0,0,8,!!!!\n"
    )
    assert _replay(str(path)) == 1
    assert f"{path}:3: not a valid python-can CSV log: expected base64 data, got '!!!!'" in capsys.readouterr().err


def test_f5_csv_is_read_like_python_can_writes_it(tmp_path: Path) -> None:
    import can

    path = tmp_path / "w.csv"
    msgs = [
        can.Message(timestamp=1.5, arbitration_id=0x25, is_extended_id=False, data=bytes(range(8))),
        can.Message(timestamp=1.6, arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02"),
    ]
    with can.CSVWriter(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    from cvsi_can.io.logs import foreign_frames

    got = [f for _, f in foreign_frames(str(path))]
    assert [(f.timestamp_us, f.arbitration_id, f.is_extended_id, f.data) for f in got] == [
        (1_500_000, 0x25, False, bytes(range(8))),
        (1_600_000, 0x1ABCDE, True, b"\x01\x02"),
    ]


_ASC_HEAD = "date Mon Jan 1 12:00:00.000 am 2024\nbase hex  timestamps absolute\nno internal events logged\n"


@pytest.mark.parametrize(
    ("line", "why"),
    [("0.020000 1  025  Rx   d 2 11 ZZ", "not a valid ASC log"), ("0.020000 1  025  Rx   d 3 11 22", "expected 3")],
)
def test_f5_asc_with_a_bad_data_byte_names_file_and_line(
    tmp_path: Path, line: str, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "x.asc"
    path.write_text(_ASC_HEAD + "   0.010000 1  025  Rx   d 2 11 22\n   " + line + "\nEnd TriggerBlock\n")
    assert _replay(str(path)) == 1
    err = capsys.readouterr().err
    assert f"{path}:5: {why}" in err


def test_f5_a_trc_line_python_can_drops_is_an_error_and_never_printed_raw(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """python-can's TRCReader only logs "Failed to parse message '<the raw line>'" and goes on."""
    path = tmp_path / "x.trc"
    path.write_text(
        ";$FILEVERSION=1.1\n;$STARTTIME=43000.0\n"
        "     1)         1.0  Rx         0025  8  00 11 22 33 44 55 66 77\n     2)   1.5\x1b[2J\n"
    )
    assert _replay(str(path)) == 1
    err = capsys.readouterr().err
    assert f"{path}:4: not a valid TRC log (failed to parse message)" in err and "\x1b" not in err


def test_f5_unknown_suffix_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "drive.weird"
    path.write_text("hello\n")
    assert _replay(str(path)) == 1
    assert f"{path}: unknown log format '.weird'; expected candump text" in capsys.readouterr().err


# --------------------------------------------------------------------------- F6: a 100 MB line


@pytest.mark.parametrize("vectorized", [True, False])
def test_f6_over_long_line_readers_agree_and_memory_stays_bounded(
    rav4_head: Path, tmp_path: Path, vectorized: bool
) -> None:
    """A 24 MB line between good ones: with skip_bad both readers skip it (counted as 'length')
    and read the rest; without, both stop at FILE:2; neither holds the line in memory."""
    lines = rav4_head.read_bytes().splitlines(keepends=True)[:200]
    path = tmp_path / "long.log"
    with path.open("wb") as fh:
        fh.write(lines[0])
        fh.write(b"(1533245295.584930) can0 260#" + b"0" * (24 << 20) + b"\n")
        fh.writelines(lines[1:])
    cfg = load_config(None, "toyota-rav4")
    opts = ReplayOptions(skip_bad=True, vectorized=vectorized)
    tracemalloc.start()
    try:
        s = replay_file(path, cfg, options=opts)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert s.frames == 200 and s.bad.counts == {"length": 1}
    assert s.bad.examples[0].startswith(f"{path}:2: expected a line of at most")
    assert peak < 12 << 20  # half the line: it was never read whole
    with pytest.raises(candump.CandumpError, match=rf"^{path}:2: expected a line of at most") as exc:
        replay_file(path, cfg, options=ReplayOptions(vectorized=vectorized))
    assert exc.value.kind == "length"


# --------------------------------------------------------------------------- F7: --max-gap


@pytest.mark.parametrize("value", ["inf", "nan", "-1", "0", "1e-7", "0.001", "1e9"])
def test_f7_max_gap_must_be_finite_and_at_least_one_tick(
    rav4_head: Path, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _replay(str(rav4_head), "--max-gap", value) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cvsi-can replay: --max-gap ") and "expected" in err[0]


def test_f7_max_gap_of_one_tick_is_accepted(rav4_head: Path) -> None:
    rate = load_config(None, "toyota-rav4").loop.rate
    assert _replay(str(rav4_head), "--max-gap", repr(1.0 / rate)) == 0
    with pytest.raises(ValueError, match="finite"):
        replay_file(rav4_head, load_config(None, "toyota-rav4"), options=ReplayOptions(max_gap=float("inf")))


# --------------------------------------------------------------------------- F9-F11, F13, F17: config, DBC paths


def _config_with_dbc(tmp_path: Path, dbc: str) -> Path:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'profile = "default"\n[signals]\ndbc = "{dbc}"\n')
    return cfg


@needs_root
@pytest.mark.parametrize(("name", "major", "minor"), [("zero", 1, 5), ("urandom", 1, 9)])
def test_f9_config_on_a_device_is_refused_unread(tmp_path: Path, name: str, major: int, minor: int) -> None:
    dev = _mkchar(tmp_path / name, major, minor)
    with pytest.raises(ConfigError, match=rf"^{dev}: config is a character device; expected a regular file$"):
        load_config(dev)


@pytest.mark.parametrize("path", ["/proc/kmsg", "/proc/self/environ", "/proc/self/status"])
def test_f9_f11_proc_files_are_refused_as_config_and_dbc(tmp_path: Path, path: str) -> None:
    """/proc files pass a regular-file check with size 0 (kmsg blocks, environ holds secrets)."""
    if not os.path.exists(path):
        pytest.skip(f"{path} not present")
    with pytest.raises(ConfigError, match="kernel pseudo-file"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"signals\.dbc: DBC /proc/\S+ is a kernel pseudo-file"):
        load_config(_config_with_dbc(tmp_path, path))


def test_f9_fifo_as_config_or_dbc_does_not_hang(tmp_path: Path) -> None:
    """Run in a child so that the old behaviour (blocking in open() for ever) fails the test
    instead of hanging the suite."""
    fifo = tmp_path / "c.fifo"
    os.mkfifo(fifo)
    code = (
        "import sys\nfrom cvsi_can.config import load_config, ConfigError\n"
        f"for args in (({str(fifo)!r},), ({str(_config_with_dbc(tmp_path, str(fifo)))!r},)):\n"
        "    try:\n        load_config(*args)\n    except ConfigError as e:\n        print(e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.stdout.splitlines() == [
        f"{fifo}: config is a FIFO; expected a regular file",
        f"{tmp_path / 'c.toml'}:3: signals.dbc: DBC {fifo} is a FIFO; expected a regular file",  # line 3 sets it
    ]


def test_f9_config_cli_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(RAV4), "--config", str(tmp_path)])
    assert exc.value.code == 2
    assert (
        capsys.readouterr().err
        == f"cvsi-can: config error: {tmp_path}: config is a directory; expected a regular file\n"
    )


def test_f10_symlink_loop_and_over_long_name_are_config_errors(tmp_path: Path) -> None:
    a, b = tmp_path / "a.dbc", tmp_path / "b.dbc"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(ConfigError, match=r"signals\.dbc: cannot read DBC .*a\.dbc: Too many levels of symbolic links"):
        load_config(_config_with_dbc(tmp_path, "a.dbc"))
    with pytest.raises(ConfigError, match=r"signals\.dbc: .*File name too long"):
        load_config(_config_with_dbc(tmp_path, "x" * 300 + ".dbc"))
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    with pytest.raises(ConfigError, match=r"loop\.toml: config cannot read: Too many levels of symbolic links"):
        load_config(loop)
    with pytest.raises(ConfigError, match="File name too long"):
        load_config(tmp_path / ("y" * 300 + ".toml"))


def test_f13_dbc_parse_error_gives_the_place_never_the_content(tmp_path: Path) -> None:
    secret = tmp_path / "secret.dbc"
    secret.write_bytes(b"AWS_SECRET_ACCESS_KEY=hunter2\x00HOME=/root\x00")
    with pytest.raises(ConfigError) as exc:
        load_dbc(secret)
    text = str(exc.value)
    assert "hunter2" not in text and "HOME" not in text
    assert re.fullmatch(rf"{secret}: signals\.dbc: not a valid DBC: syntax error at line 1, column \d+", text)


def test_f17_dbc_over_the_parse_bound_is_refused_unparsed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 1 MiB: about 2 s of cantools on the development machine (docs/hardening.md F17), so over
    # the bound whatever its exact value; the 64 MB limit before the fix let it through
    big = tmp_path / "big.dbc"
    big.write_bytes(CVSI_DBC.read_bytes() + b'\nCM_ "' + b"x" * (1 << 20) + b'";\n')
    calls: list[int] = []
    monkeypatch.setattr(cantools.database, "load_string", lambda *a, **k: calls.append(1))
    assert big.stat().st_size > MAX_DBC_BYTES
    with pytest.raises(ConfigError, match=rf"DBC {big} is \d+ bytes; at most {MAX_DBC_BYTES} are read"):
        load_dbc(big)
    assert calls == []


# --------------------------------------------------------------------------- F15: output ID collides with an input


def test_f15_output_can_id_equal_to_an_input_message_is_a_config_error(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('profile = "default"\n[output]\ncan_id = 0x130\n')
    with pytest.raises(ConfigError, match=r"output\.can_id: 0x130 is the ID of message ESP_Sensors"):
        load_config(cfg)
    cfg.write_text('profile = "toyota-rav4"\n[output]\ncan_id = 0x25\n')
    with pytest.raises(ConfigError, match=r"output\.can_id: 0x25 is the ID of message STEER_ANGLE_SENSOR"):
        load_config(cfg)


def test_f15_a_foreign_message_of_the_input_dbc_counts_too(tmp_path: Path) -> None:
    dbc = tmp_path / "in.dbc"
    dbc.write_text(CVSI_DBC.read_text() + '\nBO_ 768 Gateway: 8 GW\n SG_ Alive : 0|8@1+ (1,0) [0|255] "" CVSI\n')
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'profile = "default"\n[signals]\ndbc = "{dbc}"\n[output]\ncan_id = 0x300\n')
    with pytest.raises(ConfigError, match=r"output\.can_id: 0x300 is the ID of message Gateway"):
        load_config(cfg)
    cfg.write_text(f'profile = "default"\n[signals]\ndbc = "{dbc}"\n[output]\ncan_id = 0x301\n')
    assert load_config(cfg).output.can_id == 0x301


# --------------------------------------------------------------------------- no usable data


@pytest.mark.parametrize("case", ["empty", "another bus", "all garbage", "ticks from log"])
def test_no_usable_data_says_so_and_exits_3(
    rav4_head: Path, tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "x.log"
    extra: list[str] = []
    if case == "empty":
        log.write_bytes(b"")
        want = "no usable data: the log holds no frames"
    elif case == "another bus":
        log.write_bytes(b"".join(f"({i}.000000) can0 7{i % 10:02X}#00\n".encode() for i in range(50)))
        want = "no usable data: none of its 50 frames carries a message of profile 'toyota-rav4'"
    elif case == "all garbage":
        log.write_bytes(b"not candump\n" * 20)
        extra = ["--skip-bad"]
        want = "no usable data: all 20 non-blank lines were malformed"
    else:
        log.write_bytes(rav4_head.read_bytes())
        extra = ["--ticks-from-log"]
        want = "no usable data: --ticks-from-log but the log holds no output frames"
    assert _replay(str(log), *extra) == 3
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"cvsi-can replay: {log}: {want}")
    assert _replay(str(log), *extra, "--allow-empty") == 0


def test_wrong_profile_names_the_shipped_profile_that_matches(
    rav4_head: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 17 item 6: the RAV4 log replayed with the default profile."""
    assert main(["replay", str(rav4_head)]) == 3
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "carries a message of profile 'default'" in last
    assert last.endswith("the IDs match shipped profile 'toyota-rav4' (3 of its 3 messages): try --profile toyota-rav4")


def test_directory_input_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _replay(str(tmp_path)) == 2
    assert capsys.readouterr().err == (
        f"cvsi-can replay: {tmp_path}: is a directory; expected a log file (give its files, e.g. {tmp_path}/*.log)\n"
    )


def test_missing_input_is_no_such_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _replay(str(tmp_path / "nope.log")) == 2
    assert capsys.readouterr().err == f"cvsi-can replay: {tmp_path / 'nope.log'}: no such file\n"
