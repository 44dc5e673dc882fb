"""Shared plumbing of the SocketCAN suite: where it may run, vcan0, and can-utils as peers.

Imported by ``tests/socketcan/conftest.py`` and its tests, and (by file path) by the
host-side entry point ``tests/test_socketcan_vm.py``, which must decide without
collecting this suite whether the suite runs natively or inside the VM.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RAV4_DATA = REPO / "tests" / "files" / "rav4"
CHANNEL = "vcan0"
# Never used by either shipped profile's bus nor by the RAV4 recording: marks "candump is
# listening now" so captures need no sleep-and-hope start-up delay.
SYNC_ID = 0x7F0
ARPHRD_CAN = 280  # /sys/class/net/<dev>/type of a CAN device

IN_VM_ENV = "CVSI_SOCKETCAN_VM"  # "1" inside tests/socketcan/run-in-vm's guest
MODE_ENV = "CVSI_SOCKETCAN_MODE"  # auto (default) | native | vm
CAN_UTILS = ("candump", "canplayer", "cansend", "cangen")


def in_vm() -> bool:
    return os.environ.get(IN_VM_ENV) == "1"


def vcan0_exists() -> bool:
    try:
        return int((Path("/sys/class/net") / CHANNEL / "type").read_text()) == ARPHRD_CAN
    except (OSError, ValueError):
        return False


def _vcan_module_available() -> bool:
    if Path("/sys/module/vcan").exists():
        return True
    modprobe = shutil.which("modprobe") or "/sbin/modprobe"
    try:
        # -n: dry run, nothing is loaded; exit 0 only if the module exists for this kernel.
        return subprocess.run([modprobe, "-n", "-q", "vcan"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def native_status() -> tuple[bool, str]:
    """Whether the suite can run on this kernel directly, and why (for the report header)."""
    mode = os.environ.get(MODE_ENV, "auto")
    if in_vm():
        return True, "inside the run-in-vm guest"
    if mode == "vm":
        return False, f"{MODE_ENV}=vm"
    if mode == "native":
        return True, f"{MODE_ENV}=native"
    if os.geteuid() != 0:
        return False, "not root (creating vcan0 and taking it down/up needs CAP_NET_ADMIN)"
    if vcan0_exists():
        return True, "vcan0 exists"
    if _vcan_module_available():
        return True, "the vcan module is available"
    return False, f"kernel {os.uname().release} has no vcan module"


def missing_can_utils() -> list[str]:
    return [tool for tool in CAN_UTILS if shutil.which(tool) is None]


@contextlib.contextmanager
def ensure_vcan0() -> Iterator[str]:
    """vcan0 up for the session; created (and removed afterwards) if it was not there."""
    created = False
    if not vcan0_exists():
        for cmd in (["modprobe", "vcan"], ["ip", "link", "add", "dev", CHANNEL, "type", "vcan"]):
            subprocess.run(cmd, check=True, capture_output=True, timeout=30)
        created = True
    link_up()
    try:
        yield CHANNEL
    finally:
        if created:
            subprocess.run(["ip", "link", "delete", CHANNEL], capture_output=True, timeout=30)


def link_up() -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=True, capture_output=True, timeout=30)


def link_down() -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, "down"], check=True, capture_output=True, timeout=30)


_warm: list[bool] = []


class CliProcess:
    """``cvsi-can ARGS`` as a child process: a fork of this process calling ``cvsi_can.cli.main(ARGS)``.

    That is the function the ``cvsi-can`` console script calls, in a process of its own
    (own pid, own CPU accounting, own signal handlers; stdout and stderr to ``log``).
    Forked rather than exec'd because inside the emulated VM a fresh interpreter spends
    30-45 s importing numpy, python-can and cantools over 9p; this process has them already.
    """

    def __init__(self, args: Sequence[str], log: Path, env: dict[str, str] | None = None) -> None:
        from cvsi_can.cli import build_parser, main  # the console script's entry point

        if not _warm:  # everything a subcommand imports lazily, once, in this process
            build_parser()
            for name in ("cvsi_can.daemon", "cvsi_can.replay", "cvsi_can.bench", "cvsi_can.sim", "cvsi_can.core"):
                with contextlib.suppress(ImportError):
                    importlib.import_module(name)
            _warm.append(True)

        self.args = list(args)
        self.log_path = log
        self.returncode: int | None = None
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            code = 70
            try:
                devnull = os.open(os.devnull, os.O_RDONLY)
                os.dup2(devnull, 0)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                # pytest's capture objects and log handlers are the parent's: start clean
                sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
                sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
                root = logging.getLogger()
                for handler in list(root.handlers):
                    root.removeHandler(handler)
                for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                    signal.signal(sig, signal.SIG_DFL)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                os.environ.update(env or {})
                sys.argv = ["cvsi-can", *self.args]
                code = int(main(self.args) or 0)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except BaseException:
                traceback.print_exc()
                code = 1
            finally:
                with contextlib.suppress(Exception):
                    sys.stdout.flush()
                    sys.stderr.flush()
                os._exit(code)
        os.close(fd)
        self.pid = pid

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(["cvsi-can", *self.args], timeout or 0)
            time.sleep(0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")


def run_cli(args: Sequence[str], log: Path, *, timeout: float = 600.0) -> str:
    """Run ``cvsi-can ARGS`` to completion; its output, or AssertionError naming the exit code."""
    proc = CliProcess(args, log)
    try:
        code = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise AssertionError(f"cvsi-can {' '.join(args)}: still running after {timeout} s:\n{proc.output()}") from None
    if code != 0:
        raise AssertionError(f"cvsi-can {' '.join(args)} exited {code}:\n{proc.output()}")
    return proc.output()


# ---------------------------------------------------------------------------------------
# candump -L lines


@dataclass(frozen=True)
class Frame:
    timestamp: float
    channel: str
    arbitration_id: int
    data: bytes
    is_extended_id: bool


_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")


def parse_candump_l(text: str, *, keep_sync: bool = False) -> list[Frame]:
    """Frames of ``candump -L`` output; any other line is an error, not skipped."""
    frames = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _LINE.match(line)
        if m is None:
            raise ValueError(f"candump -L line {lineno}: cannot parse {line!r}")
        ts, chan, can_id, data = m.groups()
        frame = Frame(float(ts), chan, int(can_id, 16), bytes.fromhex(data), len(can_id) == 8)
        if keep_sync or frame.arbitration_id != SYNC_ID:
            frames.append(frame)
    return frames


class Candump:
    """``candump -L`` on vcan0 writing to a file, started and proven to be listening.

    ``ids`` are exact-ID kernel filters (None: everything); the sync ID is always let
    through. The file, not a pipe: candump's stdout must never block the capture.
    """

    def __init__(self, out: Path, ids: Sequence[int] | None = None, extra: Sequence[str] = ()) -> None:
        self.out = out
        spec = CHANNEL
        if ids is not None:
            # mask C00007FF: ID bits plus the EFF and RTR flags, so a 29-bit frame whose low
            # 11 bits happen to match does not pass (cangen floods random 29-bit IDs)
            spec += "," + ",".join(f"{i:03X}:C00007FF" for i in (*ids, SYNC_ID))
        self._fh = out.open("wb")
        self.proc = subprocess.Popen(["candump", "-L", *extra, spec], stdout=self._fh, stderr=subprocess.PIPE)
        self._sync()

    def _sync(self, timeout: float = 60.0) -> None:
        """Send sync frames until one more than before has reached the file.

        At start this proves candump is listening; before stopping, that every frame sent
        before the call has been read and written (frames still queued in the socket when
        candump gets SIGINT would be lost).
        """
        marker = f"{SYNC_ID:03X}#".encode()
        seen = self.out.read_bytes().count(marker)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"candump exited {self.proc.returncode}: {self.proc.stderr.read()!r}")  # type: ignore[union-attr]
            cansend(f"{SYNC_ID:03X}#00")
            for _ in range(10):
                time.sleep(0.05)
                if self.out.read_bytes().count(marker) > seen:
                    return
        raise RuntimeError(f"candump did not write its sync frame within {timeout} s")

    def stop(self) -> list[Frame]:
        """Flush (by ending candump with SIGINT, as a user's Ctrl-C) and parse the capture."""
        if self.proc.poll() is None:
            self._sync()
            self.proc.send_signal(2)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._fh.close()
        return parse_candump_l(self.out.read_text())

    def __enter__(self) -> Candump:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def cansend(frame: str) -> None:
    subprocess.run(["cansend", CHANNEL, frame], check=True, capture_output=True, timeout=30)


# ---------------------------------------------------------------------------------------
# processes


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (/proc/<pid>/stat fields 14 and 15), in seconds."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2 :].split()  # the comm field may contain spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stop_process(proc: subprocess.Popen[bytes] | CliProcess, timeout: float = 60.0) -> int:
    """SIGINT (what a user or systemd sends first), then kill if it does not end."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    code = proc.poll()
    assert code is not None
    return code


class Notifications:
    """An sd_notify(3) socket standing in for systemd: the daemon's READY=1 and STATUS= lines."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.settimeout(0.2)
        self.messages: list[tuple[float, dict[str, str]]] = []  # (monotonic, fields)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                raw = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            fields = dict(line.split("=", 1) for line in raw.decode(errors="replace").splitlines() if "=" in line)
            with self._lock:
                self.messages.append((time.monotonic(), fields))

    def statuses(self, since: float = 0.0) -> list[str]:
        with self._lock:
            return [f["STATUS"] for t, f in self.messages if "STATUS" in f and t >= since]

    def wait_for(self, predicate: Callable[[dict[str, str]], bool], timeout: float, since: float = 0.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if any(predicate(f) for t, f in self.messages if t >= since):
                    return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._sock.close()


class DaemonProc:
    """``cvsi-can -v run -i socketcan -c vcan0`` as a child, with systemd's notify socket faked.

    Started means READY=1 arrived: the daemon sends it after its first tick went out on an
    open bus, so nothing needs a start-up sleep.
    """

    def __init__(self, workdir: Path, *args: str, ready_timeout: float = 120.0) -> None:
        self.log_path = workdir / "daemon.log"
        self.notify = Notifications(workdir / "notify.sock")
        self.args = ["-v", "run", "-i", "socketcan", "-c", CHANNEL, *args]
        self.proc = CliProcess(self.args, self.log_path, env={"NOTIFY_SOCKET": str(self.notify.path)})
        self.pid = self.proc.pid
        self._stopped = False
        if not self.notify.wait_for(lambda f: f.get("READY") == "1", ready_timeout):
            self.stop()
            raise AssertionError(
                f"daemon not READY within {ready_timeout} s (exit {self.proc.returncode}); log:\n{self.log()}"
            )

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def last_status(self) -> str:
        statuses = self.notify.statuses()
        return statuses[-1] if statuses else ""

    def wait_fed(self, frames: int, timeout: float = 120.0) -> int:
        """Wait until the daemon has taken ``frames`` frames off its socket (STATUS, once a second).

        Under emulation the daemon can lag the player by seconds; stopping it before it has
        read what is queued would look like loss. Returns the last count seen.
        """
        deadline = time.monotonic() + timeout
        seen = -1
        while time.monotonic() < deadline:
            status = self.last_status()
            seen = status_field(status, "frames") if status else -1
            if seen >= frames:
                break
            time.sleep(0.3)
        return seen

    def cpu_seconds(self) -> float:
        return cpu_seconds(self.pid)

    def stop(self) -> int:
        code = stop_process(self.proc)
        if not self._stopped:
            self._stopped = True
            self.notify.close()
        return code

    def __enter__(self) -> DaemonProc:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def canplayer(log: Path, *, timeout: float = 600.0) -> None:
    """Play a candump -L log onto vcan0 with its own timing, whatever interface it was recorded on."""
    names = sorted({line.split()[1] for line in log.read_text().splitlines() if line.strip()})
    mapping = [f"{CHANNEL}={name}" for name in names]
    subprocess.run(["canplayer", "-I", str(log), *mapping], check=True, capture_output=True, timeout=timeout)


def slice_log(src: Path, dst: Path, seconds: float, start: float = 0.0) -> Path:
    """``seconds`` of a candump -L log from ``start`` s after its first frame (short VM runs)."""
    out = []
    t0 = None
    for line in src.read_text().splitlines():
        ts = float(line[1 : line.index(")")])
        t0 = ts if t0 is None else t0
        if ts - t0 > start + seconds:
            break
        if ts - t0 >= start:
            out.append(line)
    dst.write_text("\n".join(out) + "\n")
    return dst


def status_field(status: str, name: str) -> int:
    """An integer from the daemon's STATUS= summary, e.g. ``frames 1259`` -> 1259."""
    m = re.search(rf"\b{name} (\d+)", status)
    if m is None:
        raise AssertionError(f"no {name!r} in daemon status {status!r}")
    return int(m.group(1))


def kernel_can_tx_frames() -> int:
    """Frames transmitted on all CAN interfaces since boot (/proc/net/can/stats, TXF)."""
    m = re.search(r"(\d+) transmitted frames", Path("/proc/net/can/stats").read_text())
    assert m is not None
    return int(m.group(1))
