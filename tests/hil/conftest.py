"""Fixtures for hardware-in-the-loop tests on real kernel interfaces.

HIL tests talk to the kernel, not to python-can's in-process ``virtual`` bus: SocketCAN
``vcan0`` and the ``vivid`` V4L2 test driver. Where those are absent the fixtures skip with
the reason, so a plain ``pytest`` on a machine without CAN stays green. ``tools/hil-run``
runs this suite natively when the kernel has them, otherwise inside ``tools/hil-vm``; it sets
``ROBOTSTACK_HIL_REQUIRE`` so that there a missing interface *fails* instead of skipping.

Environment:

- ``ROBOTSTACK_HIL_REQUIRE``: comma list of ``can``, ``video``, ``hid``; those facilities must
  be present (missing → test error, not skip).
- ``ROBOTSTACK_HIL_CAN_CHANNEL``: the SocketCAN interface (default ``vcan0``).
- ``ROBOTSTACK_HIL_VIDEO_DEVICE``: the vivid capture node (default: found through sysfs).
- ``ROBOTSTACK_HIL_UHID``: the user-space HID node (default ``/dev/uhid``).
- ``ROBOTSTACK_HIL_TIMEOUT_SCALE``: factor applied to every timeout (default 1 natively,
  20 inside ``tools/hil-vm``, where software emulation runs Python about 15x slower).

Timing: inside the VM everything is slow and jittery. Use ``hil_timing.timeout(s)`` for every
wait, wait for events (a peer's READY line, a frame) rather than sleeping, and assert on
latency only where it means something.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import pytest

ARPHRD_CAN = 280
IFF_UP = 0x1
VM_TIMEOUT_SCALE = 20.0


# --------------------------------------------------------------------------- availability


def _required() -> set[str]:
    raw = os.environ.get("ROBOTSTACK_HIL_REQUIRE", "")
    return {part.strip() for part in raw.split(",") if part.strip()}


def unavailable(facility: str, reason: str) -> NoReturn:
    """Skip the test because ``facility`` is missing, or fail when the run requires it."""
    if facility in _required():
        pytest.fail(
            f"HIL: {reason} (ROBOTSTACK_HIL_REQUIRE={os.environ['ROBOTSTACK_HIL_REQUIRE']})",
            pytrace=False,
        )
    pytest.skip(f"HIL: {reason}; run the HIL suite with tools/hil-run (see docs/hil.md)")


def can_problem(channel: str) -> str | None:
    """Why ``channel`` cannot be used as a SocketCAN interface, or ``None`` when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel refuses AF_CAN raw sockets ({exc.strerror or exc})"
    with sock:
        sysfs = Path("/sys/class/net") / channel
        if not sysfs.is_dir():
            return f"no interface {channel} (create it: ip link add dev {channel} type vcan)"
        try:
            if int((sysfs / "type").read_text()) != ARPHRD_CAN:
                return f"{channel} is not a CAN interface"
            if not int((sysfs / "flags").read_text(), 16) & IFF_UP:
                return f"{channel} is down (ip link set up {channel})"
        except (OSError, ValueError) as exc:
            return f"cannot read {sysfs}: {exc}"
        try:
            sock.bind((channel,))
        except OSError as exc:
            return f"cannot bind a CAN_RAW socket to {channel} ({exc.strerror or exc})"
    return None


def find_vivid_capture() -> Path | None:
    """The first vivid video-capture node (``/dev/videoN``) according to sysfs, if any."""
    nodes = sorted(
        Path("/sys/class/video4linux").glob("video*"),
        key=lambda p: int(re.sub(r"\D", "", p.name) or 0),
    )
    for node in nodes:
        try:
            name = (node / "name").read_text().strip()
        except OSError:
            continue
        # vivid names its nodes "vivid-000-vid-cap", "vivid-000-vid-out", ...
        if name.startswith("vivid") and name.endswith("vid-cap"):
            return Path("/dev") / node.name
    return None


# --------------------------------------------------------------------------- capture


def pytest_configure(config: pytest.Config) -> None:
    """Inside tools/hil-vm, move pytest's output-capture files off the 9p host mount.

    pytest captures fd 1/2 into unlinked temporary files in ``/tmp``; in the guest ``/tmp`` is
    the host's, seen through virtio-9p, where truncating an unlinked file fails with ENOENT.
    The first test that writes anything (a print, an OpenCV warning) then errors at teardown,
    and so does every later one. Restarting the global capture with ``tempfile.tempdir`` on the
    guest's tmpfs ``/dev/shm`` keeps fd-level capture working.
    """
    shm = Path("/dev/shm")
    if os.environ.get("HIL_VM") != "1" or not (shm.is_dir() and os.access(shm, os.W_OK)):
        return
    capture = config.pluginmanager.getplugin("capturemanager")
    if capture is None or not capture.is_globally_capturing():
        return
    previous = tempfile.tempdir
    tempfile.tempdir = str(shm)
    try:
        capture.stop_global_capturing()
        capture.start_global_capturing()
        capture.suspend_global_capture()  # as pytest leaves it between tests
    finally:
        tempfile.tempdir = previous


# --------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class HilTiming:
    """Timeouts that hold under emulation: every wait in a HIL test goes through ``timeout``."""

    scale: float
    in_vm: bool

    def timeout(self, seconds: float) -> float:
        """``seconds`` as meant on a lab PC, scaled for this machine."""
        return seconds * self.scale

    def wait_until(
        self, predicate: Callable[[], bool], seconds: float, what: str, poll_s: float = 0.02
    ) -> None:
        """Poll ``predicate`` until true; fail naming ``what`` after ``timeout(seconds)``."""
        deadline = time.monotonic() + self.timeout(seconds)
        while not predicate():
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {self.timeout(seconds):.0f} s waiting for {what}")
            time.sleep(poll_s)


@pytest.fixture(scope="session")
def hil_timing() -> HilTiming:
    """Timeout scaling for this machine (x20 inside tools/hil-vm, x1 natively)."""
    in_vm = os.environ.get("HIL_VM") == "1"
    default = VM_TIMEOUT_SCALE if in_vm else 1.0
    scale = float(os.environ.get("ROBOTSTACK_HIL_TIMEOUT_SCALE", default))
    return HilTiming(scale=scale, in_vm=in_vm)


# --------------------------------------------------------------------------- CAN


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The name of a usable, up SocketCAN interface (``vcan0``); skips when there is none."""
    channel = os.environ.get("ROBOTSTACK_HIL_CAN_CHANNEL", "vcan0")
    problem = can_problem(channel)
    if problem is not None:
        unavailable("can", problem)
    return channel


@pytest.fixture
def socketcan_bus(vcan_channel: str) -> Iterator[Callable[..., Any]]:
    """Factory ``socketcan_bus(**kwargs) -> can.BusABC`` on ``vcan_channel``; all are shut down.

    Keyword arguments go to ``can.Bus`` (e.g. ``can_filters=[...]``, ``receive_own_messages``).
    """
    import can

    buses: list[can.BusABC] = []

    def open_bus(**kwargs: Any) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=vcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield open_bus
    for bus in buses:
        bus.shutdown()


@dataclass(frozen=True)
class CanUtils:
    """Paths of the can-utils programs, independent peers on the bus."""

    candump: str
    cansend: str
    cangen: str


@pytest.fixture(scope="session")
def can_utils(vcan_channel: str) -> CanUtils:
    """``candump``, ``cansend``, ``cangen`` from Debian's can-utils; skips when not installed."""
    paths = {name: shutil.which(name) for name in ("candump", "cansend", "cangen")}
    missing = [name for name, path in paths.items() if path is None]
    if missing:
        unavailable("can", f"can-utils not installed (missing {', '.join(missing)})")
    return CanUtils(**{name: str(path) for name, path in paths.items()})


@dataclass
class VcanLink:
    """Administrative control of the CAN interface for fault tests; restored to up afterwards."""

    channel: str
    timing: HilTiming

    def _ip(self, *args: str) -> None:
        subprocess.run(["ip", "link", "set", *args], check=True, timeout=self.timing.timeout(10))

    def down(self) -> None:
        """``ip link set <channel> down``: sends then fail with ENETDOWN."""
        self._ip("down", self.channel)

    def up(self) -> None:
        """``ip link set up <channel>``."""
        self._ip("up", self.channel)

    def is_up(self) -> bool:
        """Whether the interface's IFF_UP flag is set."""
        flags = Path(f"/sys/class/net/{self.channel}/flags").read_text()
        return bool(int(flags, 16) & IFF_UP)


@pytest.fixture
def vcan_link(vcan_channel: str, hil_timing: HilTiming) -> Iterator[VcanLink]:
    """Set ``vcan_channel`` down/up (needs CAP_NET_ADMIN); it is set up again at teardown."""
    if shutil.which("ip") is None:
        unavailable("can", "the ip command (iproute2) is not installed")
    link = VcanLink(vcan_channel, hil_timing)
    try:
        link.up()
    except (subprocess.CalledProcessError, OSError) as exc:
        pytest.skip(f"HIL: cannot administer {vcan_channel} (not root?): {exc}")
    yield link
    if not link.is_up():
        link.up()


# --------------------------------------------------------------------------- video


@dataclass(frozen=True)
class VividDevice:
    """A vivid capture node, driven through ``v4l2-ctl`` (an independent peer)."""

    path: Path
    v4l2_ctl: str
    timing: HilTiming

    def ctl(self, *args: str) -> str:
        """Run ``v4l2-ctl -d <path> ARGS`` and return its stdout; fail with its stderr."""
        proc = subprocess.run(
            [self.v4l2_ctl, "-d", str(self.path), *args],
            capture_output=True,
            text=True,
            timeout=self.timing.timeout(20),
            check=False,
        )
        if proc.returncode != 0:
            pytest.fail(f"v4l2-ctl {' '.join(args)} failed ({proc.returncode}): {proc.stderr}")
        return proc.stdout

    def select_input(self, index: int) -> None:
        """Select an input; vivid's inputs are 0 webcam, 1 TV, 2 S-Video, 3 HDMI."""
        self.ctl("-i", str(index))

    def set_format(self, width: int, height: int, pixelformat: str) -> tuple[int, int, str]:
        """Set the capture format and return what the driver actually took."""
        self.ctl(f"--set-fmt-video=width={width},height={height},pixelformat={pixelformat}")
        return self.get_format()

    def get_format(self) -> tuple[int, int, str]:
        """``(width, height, fourcc)`` of the current capture format."""
        out = self.ctl("--get-fmt-video")
        size = re.search(r"Width/Height\s*:\s*(\d+)/(\d+)", out)
        fourcc = re.search(r"Pixel Format\s*:\s*'(\w+)'", out)
        if size is None or fourcc is None:
            pytest.fail(f"cannot parse v4l2-ctl --get-fmt-video output:\n{out}")
        return int(size.group(1)), int(size.group(2)), fourcc.group(1)

    def set_control(self, name: str, value: int) -> None:
        """Set a V4L2 control, e.g. vivid's fault injectors (see ``v4l2-ctl -L``)."""
        self.ctl("-c", f"{name}={value}")


@pytest.fixture(scope="session")
def vivid_device(hil_timing: HilTiming) -> VividDevice:
    """The vivid capture node (``/dev/video0`` in tools/hil-vm); skips when vivid is absent.

    ZED2 discovery rightly ignores vivid, so pass ``vivid_device.path`` explicitly.
    """
    override = os.environ.get("ROBOTSTACK_HIL_VIDEO_DEVICE")
    path = Path(override) if override else find_vivid_capture()
    if path is None:
        unavailable("video", "no vivid V4L2 capture device (modprobe vivid n_devs=1)")
    if not path.exists():
        unavailable("video", f"{path} does not exist")
    v4l2_ctl = shutil.which("v4l2-ctl")
    if v4l2_ctl is None:
        unavailable("video", "v4l2-ctl (Debian package v4l-utils) is not installed")
    return VividDevice(path=path, v4l2_ctl=v4l2_ctl, timing=hil_timing)


@pytest.fixture(scope="session")
def uhid_path() -> Path:
    """``/dev/uhid``, the kernel's user-space HID (module ``uhid``); skips when it is absent or
    not writable (it needs root)."""
    path = Path(os.environ.get("ROBOTSTACK_HIL_UHID", "/dev/uhid"))
    if not path.exists():
        unavailable("hid", f"{path} does not exist (modprobe uhid)")
    if not os.access(path, os.R_OK | os.W_OK):
        unavailable("hid", f"{path} is not readable and writable (needs root)")
    return path


# --------------------------------------------------------------------------- peers


@dataclass
class Peer:
    """A subprocess on the other end of a kernel interface, with its output collected.

    stdout is read line by line in a thread (``expect``); stderr is kept for failure messages.
    """

    name: str
    proc: subprocess.Popen[str]
    timing: HilTiming
    lines: list[str] = field(default_factory=list)
    _stdout: queue.Queue[str | None] = field(default_factory=queue.Queue)
    _stderr: list[str] = field(default_factory=list)
    _threads: list[threading.Thread] = field(default_factory=list)
    _cursor: int = 0  # lines[:_cursor] have been looked at by expect()

    def __post_init__(self) -> None:
        assert self.proc.stdout is not None and self.proc.stderr is not None
        out, err = self.proc.stdout, self.proc.stderr

        def pump_out() -> None:
            for line in out:
                self._stdout.put(line.rstrip("\n"))
            self._stdout.put(None)

        def pump_err() -> None:
            for line in err:
                self._stderr.append(line)

        for target in (pump_out, pump_err):
            thread = threading.Thread(target=target, name=f"{self.name}-{target.__name__}")
            thread.daemon = True
            thread.start()
            self._threads.append(thread)

    @property
    def stderr(self) -> str:
        """What the peer wrote to stderr so far."""
        return "".join(self._stderr)

    def _describe(self) -> str:
        out = "\n".join(self.lines[-20:])
        return (
            f"peer {self.name!r} (pid {self.proc.pid}, exit {self.proc.poll()})\n"
            f"--- stdout (last lines) ---\n{out}\n--- stderr ---\n{self.stderr[-4000:]}"
        )

    def expect(self, pattern: str, seconds: float = 10.0) -> re.Match[str]:
        """Wait for a stdout line matching ``pattern`` (regex search); fail after the timeout."""
        regex = re.compile(pattern)
        limit = self.timing.timeout(seconds)
        deadline = time.monotonic() + limit
        while True:
            while self._cursor < len(self.lines):
                line = self.lines[self._cursor]
                self._cursor += 1
                match = regex.search(line)
                if match:
                    return match
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(
                    f"no line matching {pattern!r} within {limit:.0f} s\n{self._describe()}"
                )
            if not self._pull(remaining):
                pytest.fail(f"output ended before a line matching {pattern!r}\n{self._describe()}")

    def drain(self) -> list[str]:
        """Collect the stdout lines that have arrived, without waiting; returns ``lines``."""
        while self._pull(0.0):
            pass
        return self.lines

    def send_line(self, text: str) -> None:
        """Write one line to the peer's stdin."""
        assert self.proc.stdin is not None, "peer started without stdin"
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def wait(self, seconds: float = 10.0) -> int:
        """Wait for the peer to exit and return its status; fail (and kill it) on timeout."""
        try:
            status = self.proc.wait(timeout=self.timing.timeout(seconds))
        except subprocess.TimeoutExpired:
            self.stop()
            pytest.fail(
                f"peer did not exit within {self.timing.timeout(seconds):.0f} s\n{self._describe()}"
            )
        for thread in self._threads:
            thread.join(timeout=self.timing.timeout(5))
        while self._pull(0.0):
            pass
        return status

    def _pull(self, seconds: float) -> bool:
        """Move at most one line from the reader thread into ``lines``.

        Returns False once the output has ended and everything is in ``lines``; True if a
        line was moved or none came within ``seconds`` (the stream may still go on).
        """
        try:
            line = self._stdout.get(timeout=seconds) if seconds > 0 else self._stdout.get_nowait()
        except queue.Empty:
            return seconds > 0
        if line is None:
            self._stdout.put(None)  # keep the end marker for later calls
            return False
        self.lines.append(line)
        return True

    def stop(self) -> None:
        """SIGTERM, then SIGKILL if it does not go within a (scaled) few seconds."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=self.timing.timeout(5))
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()


SpawnPeer = Callable[..., Peer]


@contextlib.contextmanager
def _peer_spawner(timing: HilTiming) -> Iterator[SpawnPeer]:
    """A ``spawn(argv, ...) -> Peer`` factory whose peers are all stopped on exit."""
    peers: list[Peer] = []

    def spawn(
        argv: Sequence[str],
        *,
        name: str | None = None,
        stdin: bool = False,
        env: dict[str, str] | None = None,
        cwd: str | os.PathLike[str] | None = None,
    ) -> Peer:
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        proc = subprocess.Popen(
            list(argv),
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
            env=full_env,
            cwd=cwd,
        )
        peer = Peer(name=name or Path(argv[0]).name, proc=proc, timing=timing)
        peers.append(peer)
        return peer

    try:
        yield spawn
    finally:
        for peer in peers:
            peer.stop()


@pytest.fixture
def spawn_peer(hil_timing: HilTiming) -> Iterator[SpawnPeer]:
    """Factory ``spawn_peer(argv, *, name=None, stdin=False, env=None, cwd=None) -> Peer``.

    Every peer still running at teardown is stopped. ``env`` entries are added to the
    current environment.
    """
    with _peer_spawner(hil_timing) as spawn:
        yield spawn


@pytest.fixture(scope="module")
def module_spawn_peer(hil_timing: HilTiming) -> Iterator[SpawnPeer]:
    """Like ``spawn_peer``, but its peers live until the end of the test module: start an
    expensive peer (a Python process costs tens of seconds in the VM) once for several tests."""
    with _peer_spawner(hil_timing) as spawn:
        yield spawn


@pytest.fixture
def python_peer(spawn_peer: SpawnPeer) -> Callable[..., Peer]:
    """Factory ``python_peer(code, *args, **spawn_kwargs) -> Peer`` running this interpreter.

    The code sees ``args`` in ``sys.argv[1:]``; print a READY line once set up, then
    ``peer.expect("READY")`` before talking to it.
    """

    def spawn(code: str, *args: str, **kwargs: Any) -> Peer:
        kwargs.setdefault("name", "python-peer")
        return spawn_peer([sys.executable, "-c", code, *args], **kwargs)

    return spawn
