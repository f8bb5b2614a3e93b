"""The simulated robot as separate processes on a SocketCAN channel: one drive process per joint
of a robot config (``python -m tests.hil.drive --control``, kept in a :class:`DrivePool` across
tests and power-cycled for each), with the interface of
:class:`simulators.robot_world.SimRobotWorld` that the safety tests use (``drive(j)`` for fault
injection, ``truth(j)``, ``true_joints()``), served by each process over its stdin/stdout
(:mod:`simulators.cia402.control`). The frames between the drives and the controller are real
kernel CAN frames; only the simulator's ground truth and fault injection go through the pipes."""

from __future__ import annotations

import json
import subprocess
import threading
from contextlib import suppress
from pathlib import Path
from typing import Any

from config.models import RobotConfig
from simulators.cia402.control import truth_from_json
from simulators.cia402.drive import DriveTruth
from tests.hil.rig import PYTHON, ROOT


class DriveProcessError(RuntimeError):
    pass


class RemoteDrive:
    """One drive process: the fault-injection methods of :class:`SimDrive`, over its pipe."""

    def __init__(self, name: str, node_id: int, args: list[str], log_path: Path) -> None:
        self.name = name
        self.node_id = node_id
        self._lock = threading.Lock()
        with log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                [PYTHON, "-m", "tests.hil.drive", "--node", str(node_id), "--control", *args],
                cwd=ROOT,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                bufsize=1,
            )
        self.log_path = log_path

    def wait_ready(self) -> None:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise DriveProcessError(
                f"drive process {self.name} (node {self.node_id}) did not start: "
                f"{line.strip() or f'exit {self.proc.poll()}'}; log {self.log_path}"
            )

    def call(self, op: str, **fields: Any) -> DriveTruth:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        with self._lock:
            try:
                self.proc.stdin.write(json.dumps({"op": op, "node": self.node_id, **fields}) + "\n")
                self.proc.stdin.flush()
                line = self.proc.stdout.readline()
            except (BrokenPipeError, ValueError) as exc:
                raise DriveProcessError(f"drive process {self.name} is gone: {exc}") from exc
        if not line:
            raise DriveProcessError(
                f"drive process {self.name} ended (exit {self.proc.poll()}); log {self.log_path}"
            )
        reply = json.loads(line)
        if not reply.get("ok"):
            raise DriveProcessError(f"drive {self.name}: {reply.get('error')}")
        return truth_from_json(reply["truth"])

    # the SimDrive methods the safety tests call
    def truth(self) -> DriveTruth:
        return self.call("truth")

    def go_silent(self, silent: bool = True, *, deaf: bool = False) -> None:
        self.call("go_silent", silent=silent, deaf=deaf)

    def mute_pdos(self, muted: bool = True) -> None:
        self.call("mute_pdos", muted=muted)

    def raise_emcy(self, code: int, fault: bool = True, *, persistent: bool = False) -> None:
        self.call("raise_emcy", code=code, fault=fault, persistent=persistent)

    def clear_fault_cause(self, code: int | None = None) -> None:
        self.call("clear_fault_cause", code=code)

    def set_od(self, index: int, subindex: int, value: int | str) -> None:
        self.call("set_od", index=index, subindex=subindex, value=value)

    def close(self) -> None:
        """Close its stdin (the process ends its drive and exits), then make sure it has."""
        with suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class DrivePool:
    """One drive process per node id on a channel, kept across tests (a Python start-up costs
    seconds in a one-CPU guest); :class:`ProcessWorld` power-cycles the drives it takes. A
    process that died, or was started with another channel, tick rate or master id, is
    started anew. ``close()`` ends them all."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self._procs: dict[int, tuple[tuple[str, ...], RemoteDrive]] = {}

    def take(
        self, name: str, node_id: int, channel: str, rate_hz: float, master_id: int
    ) -> tuple[RemoteDrive, bool]:
        """The process of ``node_id`` (renamed ``name``) and whether it was started just now."""
        key = (channel, repr(rate_hz), str(master_id))
        have = self._procs.get(node_id)
        if have is not None and have[0] == key and have[1].proc.poll() is None:
            have[1].name = name
            return have[1], False
        if have is not None:
            have[1].close()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        args = ["--channel", channel, "--rate", repr(rate_hz), "--master-id", str(master_id)]
        drive = RemoteDrive(name, node_id, args, self.log_dir / f"drive{node_id}.log")
        self._procs[node_id] = (key, drive)
        return drive, True

    def close(self) -> None:
        for _, d in self._procs.values():
            d.close()
        self._procs.clear()


class ProcessWorld:
    """Context manager: one drive process per joint of ``config`` on its SocketCAN channel, all
    ticking and answering on enter, each drive freshly power-cycled with the settings
    :class:`SimRobotWorld` gives its drives (the config's seeds, encoder noise, tick rate, and
    each motor standing at its home position). The processes come from ``pool`` (kept after
    exit) or from a pool of its own (ended on exit)."""

    def __init__(self, config: RobotConfig, log_dir: Path, pool: DrivePool | None = None) -> None:
        if config.can.interface != "socketcan":
            raise ValueError(f"can.interface is {config.can.interface!r}: needs 'socketcan'")
        self.config = config
        self._own_pool = pool is None
        self.pool = pool if pool is not None else DrivePool(log_dir)
        self.drives: dict[str, RemoteDrive] = {}

    def __enter__(self) -> ProcessWorld:
        cfg = self.config
        try:
            started = []
            for j in cfg.joints:
                drive, new = self.pool.take(
                    j.name, j.node_id, cfg.can.channel, cfg.sim.tick_hz, cfg.can.master_node_id
                )
                self.drives[j.name] = drive
                if new:
                    started.append(drive)
            for d in started:  # started together, waited for together
                d.wait_ready()
            for i, j in enumerate(cfg.joints):
                self.drives[j.name].call(
                    "power_cycle",
                    seed=cfg.sim.seed * 1000 + i,
                    encoder_noise_counts=cfg.sim.encoder_noise_counts,
                    position_counts=j.home_position * j.to_internal * j.counts_per_unit,
                )
        except BaseException:
            self.close()
            raise
        return self

    def drive(self, joint: str) -> RemoteDrive:
        return self.drives[joint]

    def truth(self, joint: str) -> DriveTruth:
        return self.drives[joint].truth()

    def true_joints(self) -> list[float]:
        return [
            self.drives[j.name].truth().position_counts / j.counts_per_unit
            for j in self.config.joints
        ]

    def close(self) -> None:
        if self._own_pool:
            self.pool.close()

    def __exit__(self, *exc: object) -> None:
        self.close()
