"""Record and replay on vcan0: a candump -L capture of the robot's traffic through a calibrate,
scan and target sequence (the controller and one drive process per joint), checked offline
against the configuration, then replayed by can-utils' ``canplayer`` onto vcan0 with neither
drives nor controller running and checked again, live, by ``trusbot robot check-capture
--live``: the replayed frames are the captured ones, in order, at the same rates. A capture
from a real robot is checked the same way."""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import can
import pytest
import tomli_w

from drivers.capture_check import Expectations, check_capture, read_capture
from protocol.messages import RobotMode
from tests.hil.rig import HIL_TIMING, PYTHON, ROOT, RUN_DIR, VCAN
from tests.hil.world import DrivePool
from tests.robot_rig import Rig, wait_for

pytestmark = pytest.mark.hil

# the robot side of the demo: probe calibration poses, a rotary scan, a target (deg, deg, deg, mm)
CALIBRATION_POSES = [(4.0, -3.0, 0.0, 5.0), (-4.0, 3.0, 10.0, 8.0)]
SCAN_STEPS = [(0.0, 0.0, rz, 10.0) for rz in (-10.0, 0.0, 10.0)]
TARGET = (6.0, -4.0, 15.0, 25.0)


def test_capture_of_a_run_replays_and_checks(tmp_path: Path) -> None:
    capture = RUN_DIR / "replay-run.asc"
    log_path = capture.with_suffix(".log")
    pool = DrivePool(RUN_DIR / "replay-drives")
    try:
        with Rig(
            VCAN,
            tmp_path,
            interface="socketcan",
            capture=capture,
            pool=pool,
            sim__tick_hz=50.0,
            **HIL_TIMING,
        ) as rig:
            wait_for(lambda: rig.c.mode is RobotMode.DISABLED, timeout_s=20.0, what="start-up")
            rig.enable_and_home()
            for q in (*CALIBRATION_POSES, *SCAN_STEPS, TARGET):
                assert rig.move_and_wait(q)["result"] == "done"
            rig.c.disable("test")
            cfg = rig.config
    finally:
        pool.close()
    expect = Expectations(
        node_ids=tuple(j.node_id for j in cfg.joints),
        master_id=cfg.can.master_node_id,
        sync_hz=cfg.loop.rate_hz,
        heartbeat_s=cfg.drive.heartbeat_ms / 1000,
        master_heartbeat_s=cfg.drive.master_heartbeat_ms / 1000,
    )
    recorded = read_capture(log_path)
    offline = check_capture(recorded, expect)
    assert offline.ok, offline.problems
    assert offline.span_s > 5.0 and offline.kinds["rpdo1"] > 4 * 100

    # replay with nothing else on the bus; the CLI listens for the whole replay
    cfg_path = tmp_path / "robot.toml"
    cfg_path.write_text(tomli_w.dumps(cfg.model_dump(mode="json", exclude_none=True)))
    (RUN_DIR / "replay-report.json").write_text(json.dumps(offline.to_json(), indent=2))
    listen_s = offline.span_s + 3.0
    checker = subprocess.Popen(
        [PYTHON, "-m", "client.cli", "robot", "check-capture", "--config", str(cfg_path),
         "--live", f"socketcan:{VCAN}", "--duration", f"{listen_s:.1f}", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert checker.stderr is not None
    line = checker.stderr.readline()
    assert "listening on" in line, line
    seen = can.BufferedReader()  # and this process sees the replay frame by frame
    with can.Bus(interface="socketcan", channel=VCAN) as bus:
        notifier = can.Notifier(bus, [seen], timeout=0.05)
        t0 = time.monotonic()
        subprocess.run(["canplayer", "-I", str(log_path)], check=True, timeout=listen_s)
        played_s = time.monotonic() - t0
        time.sleep(0.5)
        notifier.stop()
    assert played_s > 0.9 * offline.span_s  # played at the capture's pace
    replayed = []
    while (m := seen.get_message(timeout=0.0)) is not None:
        replayed.append((m.arbitration_id, bytes(m.data)))
    assert replayed == [(m.arbitration_id, bytes(m.data)) for m in recorded]  # all, in order
    out, err = checker.communicate(timeout=listen_s + 30)
    live = json.loads(out)
    (RUN_DIR / "replay-live-report.json").write_text(json.dumps(live, indent=2))
    assert checker.returncode == 0, (live["problems"], err)
    assert live["frames"] == offline.frames
    assert live["kinds"] == offline.to_json()["kinds"]
    assert offline.sync is not None
    assert math.isclose(live["sync_period_ms"]["mean_ms"], offline.sync.mean_ms, rel_tol=0.02)
    for n in expect.node_ids:
        assert math.isclose(live["rpdo_per_sync"][str(n)], offline.rpdo_per_sync[n], abs_tol=0.02)
