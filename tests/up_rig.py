"""``trusbot up --sim`` as a real process tree (the CLI, its guidance and workstation
children) on free ports in a private folder, for the supervision tests and
bench/robustness.py: its log lines, its process tree from ``/proc``, and kill helpers."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from config.models import default_sim_text
from tests.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
"""The checkout these tests belong to: ``up`` runs its code (PYTHONPATH), whatever the venv."""


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children in other process groups included)."""
    parent: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            parent[int(p.name)] = int(fields[1])
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        nxt = {c for c, pp in parent.items() if pp in frontier and c not in out}
        out |= nxt
        frontier = nxt
    return out


def write_config(folder: Path, restart: bool = False, guidance_port: int | None = None,
                 secure: Path | None = None) -> tuple[Path, int, int]:
    """sim.toml on free ports (robot, guidance: ``guidance_port`` if given); relative paths
    land in ``folder``. ``secure``: a ``trusbot security init`` folder whose robot and
    guidance files the services use (TLS on the ports those files name)."""
    if secure is not None:
        robot_file, guidance_file = secure / "robot" / "zenoh.json5", secure / "guidance" / \
            "zenoh.json5"
        text = default_sim_text()
        for section, f in (("[zenoh]\n", robot_file), ("[guidance.zenoh]\n", guidance_file)):
            text = text.replace(section, f'{section}config_file = "{f}"\n', 1)
        text += f'\n[workstation]\nconfig_file = "{secure / "ws1" / "zenoh.json5"}"\n'
        # the files' endpoints stand: drop the plain ones of sim.toml
        text = "\n".join(ln for ln in text.splitlines()
                         if not ln.startswith(("listen = [\"tcp/", "connect = [\"tcp/")))
        path = folder / "sim.toml"
        path.write_text(text + "\n")
        return path, 0, 0
    robot, guidance = free_port(), guidance_port or free_port()
    text = (default_sim_text()
            .replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{robot}")
            .replace("tcp/127.0.0.1:7448", f"tcp/127.0.0.1:{guidance}"))
    if restart:
        text += "\n[supervision]\nrestart = true\nmax_restarts = 2\n"
    path = folder / "sim.toml"
    path.write_text(text)
    return path, robot, guidance


class Up:
    """``trusbot up --sim -c <folder>/sim.toml`` started in ``folder``; ``wait_for(text)``
    blocks until a log line contains it."""

    def __init__(self, folder: Path, *args: str, restart: bool = False,
                 workstation: bool = True, guidance_port: int | None = None,
                 secure: Path | None = None) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.config, self.robot_port, self.guidance_port = write_config(
            folder, restart, guidance_port, secure)
        env = dict(os.environ)
        env["TRUSBOT_WORKSTATION_PORT"] = str(free_port()) if workstation else "off"
        env["PYTHONPATH"] = str(ROOT)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            [str(Path(sys.executable).parent / "trusbot"), "up", "--sim", "-c", str(self.config),
             *args],
            cwd=folder, env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._cond:
                self.lines.append(line.rstrip())
                self._cond.notify_all()

    def log(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for(self, text: str, timeout_s: float = 120.0, after: int = 0) -> int:
        """Index of the first log line from ``after`` on that contains ``text``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for i in range(after, len(self.lines)):
                    if text in self.lines[i]:
                        return i
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"no log line with {text!r}; log:\n{self.log()[-4000:]}")
                self._cond.wait(min(left, 0.5))

    def children(self) -> set[int]:
        return descendants(self.proc.pid)

    def child_pid(self, name: str) -> int:
        """The pid ``up`` logged for its ``name`` child (``... up in process N``)."""
        for line in reversed(self.lines):
            if name in line and "up in process" in line:
                return int(line.split("up in process", 1)[1].split()[0])
        raise AssertionError(f"no pid logged for {name}:\n{self.log()[-2000:]}")

    def close(self) -> None:
        """SIGTERM to the tree still standing, then SIGKILL."""
        pids = self.children()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        for pid in pids:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        self._reader.join(timeout=5.0)
