"""Hardware-in-loop rig on SocketCAN ``vcan0``: simulated drives as separate processes, a
candump-style capture of the bus, and helpers to read CiA 402 frames from it.

Frame timestamps are the kernel's receive times (``can.Message.timestamp``, wall clock), so
bounds are measured on the wire, not on when a Python thread got round to a frame.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import can

from drivers.cia402 import State, decode_state

VCAN = "vcan0"
ROOT = Path(__file__).resolve().parents[2]
CAPTURE_DIR = ROOT / "var" / "hil"
#: this run's captures and logs
RUN_DIR = CAPTURE_DIR / time.strftime("%Y%m%d-%H%M%S")
PYTHON = sys.executable
NODES = (1, 2, 3, 4)
MASTER_ID = 127
EMCY_HEARTBEAT = 0x8130
# Timing of the hil configuration. The suite runs in a 2-vCPU VM, under software emulation
# where the machine has no hardware KVM (scripts/hil-vm): Python there is ~10x slower than on
# the host, its start-up far slower, and seven processes share the two vCPUs. The periods are
# four times sim.toml's (heartbeats 200 ms, consumer 1 s, loop and SYNC 25 Hz; SDO timeout 5 s,
# enable steps 5 s). Every bound below is computed from these values, as specified (3
# heartbeat periods + one loop period), so the tests check the same rule at a slower clock.
HIL_TIMING: dict[str, Any] = {
    "drive__heartbeat_ms": 200,
    "drive__master_heartbeat_ms": 200,
    "drive__master_timeout_ms": 1000,
    "loop__rate_hz": 25.0,
    "can__sdo_timeout_s": 5.0,
    "drive__enable_timeout_s": 5.0,  # confirmation deadline of the enable steps (sim.toml: 1 s)
}
POLL_S = 0.05

DRIVE_TICK_HZ = 25.0  # drive processes' physics/heartbeat tick: the SYNC rate (light for a VM)


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0, what: str = "condition") -> None:
    """Poll ``cond`` every ``POLL_S`` until true or ``timeout_s``. Slower than the unit tests'
    5 ms: under emulation a test thread polling the controller (``ctrl.state()`` builds the
    whole state) at 200 Hz takes the GIL from the control loop it is watching."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(POLL_S)


#: set (to 1) where vcan0 must be there, as in scripts/hil-uml's guest: a missing bus then fails
#: the run instead of skipping every hil test (a run that tested nothing must not pass)
HIL_REQUIRED = "TRUSBOT_HIL_REQUIRE"


def hil_required() -> bool:
    return os.environ.get(HIL_REQUIRED, "") not in ("", "0")


def vcan_missing_reason(channel: str = VCAN) -> str | None:
    """None if a raw CAN socket can be bound to ``channel``, else why not (for pytest.skip)."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return (
            f"the kernel has no SocketCAN (AF_CAN socket: {exc.strerror}); "
            "run scripts/hil-vm to run the hil suite in a VM with a CAN-capable kernel"
        )
    try:
        sock.bind((channel,))
    except OSError as exc:
        return (
            f"no CAN interface {channel} ({exc.strerror}); create it with "
            f"'ip link add dev {channel} type vcan && ip link set up {channel}'"
        )
    finally:
        sock.close()
    return None


# What the tests look at (kernel acceptance filter of their listener): NMT, SYNC and EMCY
# (0x000-0x0FF), TPDO1 (0x180-0x1FF), RPDO1 (0x200-0x27F), SDO (0x580-0x67F), heartbeats
# (0x700-0x77F).
ASSERTED_FRAMES: list[can.typechecking.CanFilter] = [
    {"can_id": 0x000, "can_mask": 0x700},
    {"can_id": 0x180, "can_mask": 0x780},
    {"can_id": 0x200, "can_mask": 0x780},
    {"can_id": 0x580, "can_mask": 0x780},
    {"can_id": 0x600, "can_mask": 0x780},
    {"can_id": 0x700, "can_mask": 0x780},
]
# A socket that only sends: its filter matches no frame (one extended id nobody uses).
NO_FRAMES: list[can.typechecking.CanFilter] = [
    {"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}
]


class Candump:
    """can-utils' ``candump -L`` on the channel, writing every frame (kernel timestamps) to
    ``PATH.log`` in a C process: a flooded bus costs the Python processes nothing. ``close()``
    ends it and has python-can convert the log to ``PATH`` (ASC, candump-style, for
    ``can_logconvert``/``can_player``/viewers)."""

    def __init__(self, path: Path, channel: str = VCAN) -> None:
        self.path = path
        self.log_path = path.with_suffix(".log")
        with self.log_path.open("wb") as out:
            self.proc = subprocess.Popen(["candump", "-L", channel], stdout=out)
        time.sleep(0.2)  # its socket is bound by then (a C program, not a Python start-up)
        if self.proc.poll() is not None:
            raise RuntimeError(f"candump -L {channel} exited with {self.proc.returncode}")

    def times(self, cob_id: int) -> list[float]:
        """Kernel timestamps of the ``cob_id`` frames logged so far (stdio-buffered: the last
        few KiB may still be in candump)."""
        tag = f" {cob_id:03X}#"
        out = []
        with self.log_path.open() as f:
            for line in f:
                if tag in line:
                    out.append(float(line[1 : line.index(")")]))
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        with can.LogReader(str(self.log_path)) as reader, can.ASCWriter(str(self.path)) as asc:
            for msg in reader:
                asc.on_message_received(msg)


#: The recorder's SocketCAN receive buffer: 16 MiB, about 20,000 frames (each takes about 800
#: bytes of kernel memory), over a minute of the hil suite's traffic.
RECORDER_RCVBUF = 16 << 20
_SO_RCVBUFFORCE = 33  # Linux: SO_RCVBUF beyond net.core.rmem_max, for root (the hil guest)


def raise_receive_buffer(bus: can.BusABC) -> None:
    """Raise a SocketCAN bus's receive buffer to :data:`RECORDER_RCVBUF` (other buses: nothing)."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, RECORDER_RCVBUF)
    except PermissionError:  # not root: as far as rmem_max lets
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECORDER_RCVBUF)


class Capture(can.Listener):
    """The frames the tests assert on, kept in memory (kernel filter: ``ASSERTED_FRAMES``), and
    the full candump-style capture of the same span (:class:`Candump`) in ``path``."""

    def __init__(self, path: Path, channel: str = VCAN) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.channel = channel
        self.dump = Candump(path, channel)
        self.bus = can.Bus(interface="socketcan", channel=channel, can_filters=ASSERTED_FRAMES)
        raise_receive_buffer(self.bus)
        self._frames: dict[int, list[can.Message]] = {}
        self._lock = threading.Lock()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)
        self._closed = False

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._frames.setdefault(msg.arbitration_id, []).append(msg)

    def select(
        self, cob_id: int | None = None, after: float = 0.0, before: float = float("inf")
    ) -> list[can.Message]:
        with self._lock:
            if cob_id is None:
                frames = sorted(
                    (m for ms in self._frames.values() for m in ms), key=lambda m: m.timestamp
                )
            else:
                frames = list(self._frames.get(cob_id, ()))
        return [m for m in frames if after <= m.timestamp < before]

    def wire_times(
        self, cob_id: int, after: float = 0.0, before: float = float("inf")
    ) -> list[float]:
        """Kernel timestamps of ``cob_id`` frames from the full capture (any id, flood too)."""
        return [t for t in self.dump.times(cob_id) if after <= t < before]

    def wait_for(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        wait_for(cond, timeout_s, what)

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.notifier.stop()
        self.bus.shutdown()
        self.dump.close()


def tpdo1(msg: can.Message) -> tuple[int, int, int]:
    """(statusword, position counts, mode display) of a TPDO1 frame."""
    sw, pos, mode = struct.unpack("<Hib", bytes(msg.data))
    return sw, pos, mode


def tpdo1_state(msg: can.Message) -> State:
    return decode_state(tpdo1(msg)[0])


def rpdo1(msg: can.Message) -> tuple[int, int]:
    """(controlword, target counts) of an RPDO1 frame."""
    cw, target = struct.unpack("<Hi", bytes(msg.data))
    return cw, target


def emcy_code(msg: can.Message) -> int:
    return int.from_bytes(bytes(msg.data[:2]), "little")


class Allowance:
    """The guest's scheduling allowance, measured at the start of the run on this machine.

    Over ``duration_s`` with the drive processes running, the capture's candump logging and this
    process at work: (a) SDO upload round trips to every drive at the loop rate, request to
    response on the wire (a drive's receive thread waking for a frame and answering); (b) the
    lateness of every drive heartbeat beyond its configured period (a drive's tick thread);
    (c) the lateness of this process's own periodic wake-ups at the loop rate (the control
    loop's timer). ``s`` is the worst of the three: the delay any of these processes was seen
    to add to a reaction it owed, which the bounds add to the configured timing.
    """

    def __init__(self, sdo_rtt_s: float, tick_late_s: float, wake_late_s: float) -> None:
        self.sdo_rtt_s = sdo_rtt_s
        self.tick_late_s = tick_late_s
        self.wake_late_s = wake_late_s
        self.s = max(sdo_rtt_s, tick_late_s, wake_late_s)

    def __str__(self) -> str:
        return (
            f"scheduling allowance {self.s * 1e3:.0f} ms (measured: worst drive SDO round trip "
            f"{self.sdo_rtt_s * 1e3:.1f} ms, worst drive heartbeat lateness "
            f"{self.tick_late_s * 1e3:.1f} ms, worst loop-rate wake-up lateness "
            f"{self.wake_late_s * 1e3:.1f} ms)"
        )

    @classmethod
    def measure(cls, capture: Capture, nodes: Sequence[int], duration_s: float = 6.0) -> Allowance:
        period_s = 1.0 / HIL_TIMING["loop__rate_hz"]
        hb_s = HIL_TIMING["drive__heartbeat_ms"] / 1e3
        # requests from a socket of their own: the capture's socket sees them on the wire
        sender = can.Bus(interface="socketcan", channel=capture.channel, can_filters=NO_FRAMES)
        try:
            t0 = time.time()
            wake_late = 0.0
            next_t = time.monotonic()
            while time.time() - t0 < duration_s:
                for n in nodes:  # SDO upload of the statusword 0x6041:00
                    sender.send(
                        can.Message(
                            arbitration_id=0x600 + n,
                            data=bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]),
                            is_extended_id=False,
                        )
                    )
                next_t += period_s
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                wake_late = max(wake_late, time.monotonic() - next_t)
            t1 = time.time()
        finally:
            sender.shutdown()
        time.sleep(1.0)  # the last answers
        rtt = 0.0
        tick_late = 0.0
        for n in nodes:
            requests = [m.timestamp for m in capture.select(0x600 + n, t0, t1)]
            responses = [m.timestamp for m in capture.select(0x580 + n, t0)]
            if not requests or len(responses) < len(requests):
                raise AssertionError(
                    f"drive {n} answered {len(responses)} of {len(requests)} SDO requests"
                )
            for req, resp in zip(requests, responses, strict=False):
                rtt = max(rtt, resp - req)
            hbs = [m.timestamp for m in capture.select(0x700 + n, t0, t1)]
            for a, b in itertools.pairwise(hbs):
                tick_late = max(tick_late, b - a - hb_s)
        return cls(rtt, tick_late, wake_late)


class DriveProcesses:
    """One drive process per node on the channel (``python -m tests.hil.drive``: the simulated
    CiA 402 drive with a kernel acceptance filter for its own frames)."""

    def __init__(
        self,
        node_ids: Sequence[int],
        log_dir: Path,
        channel: str = VCAN,
        rate_hz: float = DRIVE_TICK_HZ,
    ) -> None:
        self.node_ids = tuple(node_ids)
        self.channel = channel
        self.rate_hz = rate_hz
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[int, subprocess.Popen[bytes]] = {}

    def start(self, node: int) -> None:
        log = (self.log_dir / f"drive{node}.log").open("ab")
        args = ["--node", str(node), "--seed", str(node), "--rate", str(self.rate_hz)]
        args += ["--channel", self.channel, "--master-id", str(MASTER_ID)]
        self.procs[node] = subprocess.Popen(
            [PYTHON, "-m", "tests.hil.drive", *args],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()

    def ensure_running(self, capture: Capture, timeout_s: float = 180.0) -> None:
        """Start missing or dead drives, then wait for a heartbeat of every node."""
        t0 = time.time()
        for node in self.node_ids:
            p = self.procs.get(node)
            if p is None or p.poll() is not None:
                self.start(node)
        capture.wait_for(
            lambda: all(capture.select(0x700 + n, after=t0) for n in self.node_ids),
            timeout_s,
            f"heartbeats of drives {list(self.node_ids)}",
        )

    def kill(self, node: int) -> float:
        """SIGKILL one drive process; returns the wall time of the kill."""
        p = self.procs[node]
        t = time.time()
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10.0)
        return t

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)


class ServiceProcess:
    """The robot service (RobotService: zenoh + controller) as a process of its own."""

    def __init__(self, config_path: Path, log_path: Path) -> None:
        self.log_path = log_path
        with log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                [PYTHON, "-m", "tests.hil.robotd", str(config_path)],
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
            )

    def kill(self) -> float:
        t = time.time()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10.0)
        return t

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)


def last_before(frames: Iterable[can.Message], t: float) -> can.Message | None:
    out = None
    for m in frames:
        if m.timestamp <= t:
            out = m
    return out


def pid_alive(pid: int) -> bool:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, 0)
        return True
    return False
