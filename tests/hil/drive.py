"""``python -m tests.hil.drive --node N [--channel vcan0] [--rate HZ]``: one simulated CiA 402
drive (``simulators.cia402``, as ``trusbot sim drive`` runs it) whose SocketCAN socket has a
kernel acceptance filter for the frames a drive of node N acts on, like a real drive's CAN
controller: NMT, SYNC, its RPDOs and SDO requests, the master's heartbeat. Frames for other
nodes and unrelated traffic (the flood test's) never wake the process, which matters in a VM
under software emulation where every Python wake-up costs milliseconds."""

from __future__ import annotations

import argparse
import logging

from simulators.cia402.runner import run_drives


def drive_filters(node: int, master_id: int) -> list[dict[str, int]]:
    """python-can ``can_filters`` for the frames of the hil configuration's drive ``node``."""
    ids = [0x000, 0x080, *(base + node for base in (0x200, 0x300, 0x400, 0x500, 0x600))]
    ids.append(0x700 + master_id)
    return [{"can_id": i, "can_mask": 0x7FF} for i in ids]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--rate", type=float, default=25.0, help="tick rate in Hz")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--master-id", type=int, default=127)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("canopen").setLevel(logging.WARNING)  # no line per SDO over 9p
    run_drives(
        [args.node],
        "socketcan",
        args.channel,
        bus_kwargs={"can_filters": drive_filters(args.node, args.master_id)},
        rate_hz=args.rate,
        seed=args.seed,
    )


if __name__ == "__main__":
    main()
