"""Drive transports by name (drivers/transports.py) and each joint's object dictionary (its
``eds`` setting, default drivers/eds/trusbot_drive.eds)."""

from __future__ import annotations

import subprocess
import sys
import typing
from pathlib import Path

import pytest
from pydantic import ValidationError

from config.models import RobotConfig, _JointBase, default_sim_config
from drivers.eds import TRUSBOT_DRIVE_EDS
from drivers.transports import TRANSPORTS, drive_factory

ROOT = Path(__file__).resolve().parents[1]


def test_the_config_offers_exactly_the_registered_transports() -> None:
    offered = typing.get_args(_JointBase.model_fields["transport"].annotation)
    assert set(offered) == set(TRANSPORTS)
    for name in TRANSPORTS:
        assert callable(drive_factory(name))


def test_an_unknown_transport_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown drive transport 'ethercat': choose among can, "
                                         "serial"):
        drive_factory("ethercat")


def test_a_can_robot_never_imports_the_serial_stack() -> None:
    """Lazy, as python-can's BACKENDS: the robot service of a CAN-only robot runs without the
    serial driver's module (and whatever it pulls in) ever imported."""
    code = ("import sys; import daemon.robot.controller; "
            "print('drivers.serial_cia402' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_each_joint_names_its_eds_and_a_missing_one_is_refused(tmp_path: Path) -> None:
    cfg = default_sim_config()
    assert all(j.eds == TRUSBOT_DRIVE_EDS for j in cfg.joints)
    assert TRUSBOT_DRIVE_EDS.is_file()
    data = cfg.model_dump(mode="python")
    vendor = tmp_path / "vendor.eds"
    vendor.write_bytes(TRUSBOT_DRIVE_EDS.read_bytes())
    data["joints"][1]["eds"] = vendor
    assert RobotConfig.model_validate(data).joints[1].eds == vendor
    data["joints"][2]["eds"] = tmp_path / "missing.eds"
    with pytest.raises(ValidationError) as ei:
        RobotConfig.model_validate(data)
    text = str(ei.value)
    assert "joints.2" in text and "missing.eds" in text and "not a readable file" in text
