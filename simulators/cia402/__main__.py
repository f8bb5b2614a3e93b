"""``python -m simulators.cia402 --node 3 --interface socketcan --channel vcan0``"""

from __future__ import annotations

import argparse
import logging

from simulators.cia402.runner import run_drives


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Simulated CiA 402 drives on a CAN bus.")
    parser.add_argument(
        "--node",
        type=int,
        action="append",
        required=True,
        help="node id (repeat for several drives)",
    )
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default="vcan0", help="python-can channel")
    parser.add_argument("--rate", type=float, default=500.0, help="tick rate in Hz")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.0, help="encoder noise sigma, counts")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    run_drives(
        args.node,
        args.interface,
        args.channel,
        rate_hz=args.rate,
        seed=args.seed,
        encoder_noise_counts=args.noise,
    )


if __name__ == "__main__":
    main()
