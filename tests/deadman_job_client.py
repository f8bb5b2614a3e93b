"""A workstation process for the job dead-man test: declares its presence, starts a scan job,
prints READY with the job id, then waits to be killed."""

from __future__ import annotations

import sys
import time

from protocol.client import RobotClient, call
from protocol.keys import Keys
from protocol.messages import JobReply, ScanRequest
from protocol.zenoh_config import ZenohSettings, open_session


def main() -> None:
    endpoints = sys.argv[1:]
    with open_session(ZenohSettings(connect=endpoints)) as s:
        me = RobotClient(s, client_id="ws-job")
        token = me.declare_presence()
        me.take_control("dead-man test: this workstation runs the scan")
        r = call(s, Keys("sim").guidance_cmd("scan", "ws-job"),
                 ScanRequest(client="ws-job", start=-30, stop=30, step=1, spacing_mm=1.0),
                 JobReply, 10.0)
        print("READY", r.job.progress.job_id, flush=True)
        time.sleep(120)
        token.undeclare()


if __name__ == "__main__":
    main()
