"""Captures of the robot's bus checked without drives (drivers.capture_check, `trusbot robot
check-capture`): a real run of the controller and the simulated drives on the virtual bus,
written as a candump -L file, passes; the same capture with one defect each fails and names it.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from client.cli import app
from drivers.capture_check import Expectations, check_capture, read_capture
from protocol.messages import RobotMode
from tests.robot_rig import Rig, wait_for


def _expect(rig: Rig) -> Expectations:
    cfg = rig.config
    return Expectations(
        node_ids=tuple(j.node_id for j in cfg.joints),
        master_id=cfg.can.master_node_id,
        sync_hz=cfg.loop.rate_hz,
        heartbeat_s=cfg.drive.heartbeat_ms / 1000,
        master_heartbeat_s=cfg.drive.master_heartbeat_ms / 1000,
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Expectations]:
    """enable, home, a move and a stop on the virtual bus, as a candump -L file."""
    tmp = tmp_path_factory.mktemp("capture")
    with Rig("capture-check", tmp) as rig:
        wait_for(lambda: rig.c.mode is RobotMode.DISABLED, what="start-up")
        rig.enable_and_home()
        assert rig.move_and_wait((5, -3, 10, 12))["result"] == "done"
        rig.c.stop("test")
        wait_for(lambda: rig.c.mode is RobotMode.STOPPED, what="stopped")
        rig.recorder.flush()
        # in time order: a virtual bus stamps a frame when its sender sends it, before it is
        # queued, so two senders' frames can arrive swapped (the kernel stamps on receipt)
        frames = sorted((m for _, m in rig.recorder.since(0.0)), key=lambda m: m.timestamp)
        expect = _expect(rig)
    path = tmp / "run.log"
    with can.CanutilsLogWriter(str(path), channel="vcan0") as w:
        for m in frames:
            w.on_message_received(m)
    return path, expect


def test_a_real_run_decodes_in_order_at_the_configured_rates(
    recorded: tuple[Path, Expectations],
) -> None:
    path, expect = recorded
    frames = read_capture(path)
    rep = check_capture(frames, expect)
    assert rep.ok, rep.problems
    kinds = {"sync", "rpdo1", "tpdo1", "tpdo2", "bootup", "heartbeat", "sdo_request", "nmt"}
    assert kinds <= set(rep.kinds)
    assert rep.sync is not None
    assert math.isclose(rep.sync.mean_ms, 1e3 / expect.sync_hz, rel_tol=0.1)
    for n in expect.node_ids:
        assert math.isclose(rep.rpdo_per_sync[n], 1.0, abs_tol=0.1)
        assert math.isclose(rep.tpdo_per_sync[n], 1.0, abs_tol=0.1)
        assert math.isclose(rep.tpdo2_per_sync[n], 1.0, abs_tol=0.1)
        hb = rep.heartbeats[n]
        assert hb is not None and math.isclose(hb.mean_ms, expect.heartbeat_s * 1e3, rel_tol=0.1)
    # the stop: every drive's quick-stop controlword is in the capture
    qs = {
        m.arbitration_id - 0x200
        for m in frames
        if 0x200 < m.arbitration_id < 0x280 and len(m.data) == 6 and m.data[:2] == b"\x02\x00"
    }
    assert qs == set(expect.node_ids)


def _problems(frames: list[can.Message], expect: Expectations) -> str:
    rep = check_capture(frames, expect)
    assert not rep.ok
    return "\n".join(rep.problems)


def test_each_defect_is_named(recorded: tuple[Path, Expectations]) -> None:
    path, expect = recorded
    good = read_capture(path)
    node = expect.node_ids[1]

    every_other_sync = []
    n_sync = 0
    for m in good:
        if m.arbitration_id == 0x080:
            n_sync += 1
            if n_sync % 2:
                continue
        every_other_sync.append(m)
    p = _problems(every_other_sync, expect)
    assert "SYNC mean period" in p and "RPDO1 per SYNC" in p

    short = copy.deepcopy(good)
    i = next(k for k, m in enumerate(short) if m.arbitration_id == 0x200 + node)
    short[i].data = short[i].data[:5]
    short[i].dlc = 5
    assert "1 RPDO1 frames have the wrong length" in _problems(short, expect)

    alien = can.Message(
        timestamp=good[10].timestamp, arbitration_id=0x185, data=bytes(7), is_extended_id=False
    )
    stranger = [*good[:10], alien, *good[10:]]
    assert "frames of 0x185: not a configured node's" in _problems(stranger, expect)

    backwards = copy.deepcopy(good)
    backwards[50].timestamp = backwards[10].timestamp
    assert "go back in time" in _problems(backwards, expect)

    beats = [k for k, m in enumerate(good) if m.arbitration_id == 0x700 + node and m.data[0]]
    lost = set(beats[2:6])  # 4 heartbeats in a row: a gap of 5 periods
    gap = [m for k, m in enumerate(good) if k not in lost]
    assert f"node {node}: a heartbeat gap" in _problems(gap, expect)

    assert "no frames" in _problems([], expect)


def test_cli_exit_codes(recorded: tuple[Path, Expectations], tmp_path: Path) -> None:
    path, _ = recorded
    runner = CliRunner()
    r = runner.invoke(app, ["robot", "check-capture", str(path), "--sim"])
    # the rig ran sim.toml on the virtual bus: the embedded sim config expects the same bus
    assert r.exit_code == 0, r.output
    assert "capture OK" in r.output
    bad = tmp_path / "bad.log"
    lines = path.read_text().splitlines()
    bad.write_text("\n".join(ln for ln in lines if " 080#" not in ln) + "\n")  # no SYNC at all
    r = runner.invoke(app, ["robot", "check-capture", str(bad), "--sim", "--json"])
    assert r.exit_code == 1
    assert "fewer than 2 SYNC frames" in r.output
    r = runner.invoke(app, ["robot", "check-capture", str(tmp_path / "none.log"), "--sim"])
    assert r.exit_code == 2 and "no such file" in " ".join(r.output.split())
    r = runner.invoke(app, ["robot", "check-capture", "--sim"])
    assert r.exit_code == 2 and "--live" in r.output
