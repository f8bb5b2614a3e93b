"""``python -m tests.hil.drive --node N [--channel vcan0] [--rate HZ]``: one simulated CiA 402
drive (``simulators.cia402``, as ``trusbot sim drive`` runs it) whose SocketCAN socket has a
kernel acceptance filter for the frames a drive of node N acts on, like a real drive's CAN
controller: NMT, SYNC, its RPDOs and SDO requests, the master's heartbeat. Frames for other
nodes and unrelated traffic (the flood test's) never wake the process, which matters in a VM
under software emulation where every Python wake-up costs milliseconds.

With ``--control`` the process also serves its drive's ground truth and fault injection on
stdin/stdout (:mod:`simulators.cia402.control`, one JSON object per line), is power-cycled on
request, and ends when stdin closes: the safety tests' rig on vcan0
(``tests.hil.world.DrivePool``) keeps one such process per node for a whole module and
power-cycles its drives before each test, instead of paying a Python start-up per drive."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Mapping
from typing import Any

from simulators.cia402 import control
from simulators.cia402.drive import SimBus, SimDrive, SimDriveRunner
from simulators.cia402.runner import run_drives


def drive_filters(node: int, master_id: int) -> list[dict[str, int]]:
    """python-can ``can_filters`` for the frames of the hil configuration's drive ``node``."""
    ids = [0x000, 0x080, *(base + node for base in (0x200, 0x300, 0x400, 0x500, 0x600))]
    ids.append(0x700 + master_id)
    return [{"can_id": i, "can_mask": 0x7FF} for i in ids]


def serve_controlled(args: argparse.Namespace) -> None:
    """The drive of ``--control``: ticking on its shared bus, its truth and fault injection
    served on stdin/stdout, power-cycled on request (a fresh :class:`SimDrive` in its place, as
    a drive switched off and on: it boots, PRE-OPERATIONAL, disabled, its objects at their
    defaults), until stdin closes."""
    bus = SimBus(
        interface="socketcan",
        channel=args.channel,
        bus_kwargs={"can_filters": drive_filters(args.node, args.master_id)},
    )
    settings = {
        "seed": args.seed,
        "encoder_noise_counts": args.encoder_noise,
        "position_counts": args.position_counts,
    }
    drives = {args.node: SimDrive(args.node, bus=bus, **settings)}
    runner = SimDriveRunner(drives.values(), rate_hz=args.rate)

    def power_cycle(node: int, req: Mapping[str, Any]) -> None:
        fresh = {k: type(v)(req.get(k, v)) for k, v in settings.items()}
        old = drives[node]
        runner.remove(old)
        old.close()
        drives[node] = SimDrive(node, bus=bus, **fresh)
        runner.add(drives[node])

    runner.start()
    try:
        server = control.serve(drives, sys.stdin, sys.stdout, power_cycle)
        print("ready", flush=True)  # the first line: the drive ticks and answers
        server.join()
    finally:
        runner.stop()
        for d in drives.values():
            d.close()
        bus.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--rate", type=float, default=25.0, help="tick rate in Hz")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--master-id", type=int, default=127)
    parser.add_argument("--position-counts", type=float, default=0.0, help="true start position")
    parser.add_argument("--encoder-noise", type=float, default=0.0, help="counts (1 sigma)")
    parser.add_argument(
        "--control", action="store_true", help="serve truth and fault injection on stdin/stdout"
    )
    args = parser.parse_args(argv)
    # A drive is hardware with a processor of its own; here it shares the guest's one CPU with
    # the robot service (nice -10) and the test process. At the same priority as the service it
    # is not the one starved: its reactions are what the tests time.
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) > -10:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
    except OSError:  # not root: as it is
        pass
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr
    )
    logging.getLogger("canopen").setLevel(logging.WARNING)  # no line per SDO over 9p
    if args.control:
        serve_controlled(args)
        return
    run_drives(
        [args.node],
        "socketcan",
        args.channel,
        bus_kwargs={"can_filters": drive_filters(args.node, args.master_id)},
        rate_hz=args.rate,
        seed=args.seed,
        encoder_noise_counts=args.encoder_noise,
        position_counts=[args.position_counts],
    )


if __name__ == "__main__":
    main()
