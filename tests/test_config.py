"""Configuration: the embedded sim config is valid; a wrong file fails naming the field."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from config.models import ConfigError, default_sim_config, default_sim_text, load_config


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_embedded_sim_config_is_valid() -> None:
    cfg = default_sim_config()
    assert [j.name for j in cfg.joints] == ["ry", "rx", "rz", "d"]
    ry = cfg.joints[0]
    assert ry.lower == pytest.approx(math.radians(-45))
    # counts per radian = counts/rev · gear / 2π
    assert ry.counts_per_unit == pytest.approx(4096 * 100 / (2 * math.pi))
    d = cfg.joints[3]
    assert d.counts_per_unit == pytest.approx(4096 * 10 / 2.0)  # counts per mm


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('interface = "virtual"', 'interface = "carrier-pigeon"', "can.interface"),
        ("bitrate = 1000000", "bitrate = 5", "can.bitrate"),
        ("rate_hz = 100", "rate_hz = 5000", "loop.rate_hz"),
        ("upper_deg = 45", "upper_deg = -50", "joints.0"),
        ("node_id = 2", "node_id = 1", "joint node_id values must be unique"),
        ("master_timeout_ms = 500", "master_timeout_ms = 60", "master_timeout_ms"),
        ('listen = ["tcp/127.0.0.1:7447"]', 'listen = ["127.0.0.1:7447"]', "zenoh.listen"),
        ("[loop]", "[loop]\nbogus = 1", "loop.bogus"),
    ],
)
def test_wrong_config_names_the_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    text = default_sim_text()
    assert old in text
    with pytest.raises(ConfigError) as ei:
        load_config(_write(tmp_path, text.replace(old, new, 1)))
    assert field in str(ei.value)
    assert str(tmp_path) in str(ei.value)


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(_write(tmp_path, "[can\n"))


def test_real_hardware_config_example_is_valid(tmp_path: Path) -> None:
    text = default_sim_text().replace('interface = "virtual"', 'interface = "socketcan"')
    text = text.replace('channel = "trusbot-sim"', 'channel = "can0"')
    cfg = load_config(_write(tmp_path, text))
    assert cfg.can.interface == "socketcan"
    assert tomllib.loads(text)["can"]["channel"] == "can0"
