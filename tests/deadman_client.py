"""A workstation process for the dead-man test: declares its presence, starts a long move,
prints READY, then waits to be killed."""

from __future__ import annotations

import math
import sys
import time

from protocol.client import RobotClient
from protocol.zenoh_config import ZenohSettings, open_session


def main() -> None:
    endpoint = sys.argv[1]
    with open_session(ZenohSettings(connect=[endpoint])) as s:
        c = RobotClient(s, client_id="ws-deadman")
        token = c.declare_presence()
        c.take_control("dead-man test: this workstation moves the robot")
        c.move_joints([math.radians(40), math.radians(25), math.radians(90), 95.0],
                      speed_scale=0.3, watchdog_s=60.0)
        print("READY", flush=True)
        while True:
            c.state()  # keeps the watchdog alive: only the dead-man can stop this motion
            time.sleep(0.1)
        token.undeclare()


if __name__ == "__main__":
    main()
