"""``python -m tests.hil.robotd CONFIG.toml``: the robot service alone, until SIGTERM (or SIGKILL,
which is the point of the master-loss test). Prints ``READY`` once the service is up."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from config.models import load_config
from daemon.robot.service import RobotService, run_until_signal


def main(argv: list[str]) -> None:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    logging.getLogger("canopen").setLevel(logging.WARNING)
    config = load_config(Path(argv[0]))
    with RobotService(config):
        print("READY", flush=True)
        run_until_signal()


if __name__ == "__main__":
    main(sys.argv[1:])
