"""Round trip of an EPOS4 ReadObject over a pty at 115200 baud vs the RS232 line-rate limit.

Prints ONE JSON object. The line-rate limit is the time the request and the response take on
the wire: (request bytes + response bytes, stuffed, with DLE STX) · 10 bits / baud (8N1: start
+ 8 data + stop). A pseudo-terminal has no baud rate, so two figures are measured:

* ``pty``: the driver against the simulator as fast as the pty goes — the software overhead
  (pyserial, codec, simulator thread, scheduling);
* ``pty_paced``: the simulator holds each answer back by the wire time of request + response
  at the baud rate (``line_rate_baud``), i.e. what a real 115200 line would add.

Run: ``uv run python bench/serial_rtt.py [--samples N]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from drivers.serial.codec import OP_READ_OBJECT, OP_RESPONSE, encode_frame
from drivers.serial.epos4 import Epos4Serial, read_object_request
from simulators.serial_drive import SerialDriveSimulator

BAUD = 115200
BITS_PER_BYTE = 10
INDEX, SUBINDEX = 0x6064, 0  # position actual value


def _percentile(samples: list[float], q: float) -> float:
    ordered = sorted(samples)
    k = min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))
    return ordered[k]


def _measure(samples: int, paced: bool) -> tuple[list[float], int]:
    with (
        SerialDriveSimulator(1, seed=1, line_rate_baud=BAUD if paced else None) as sim,
        Epos4Serial(sim.port_path, baudrate=BAUD, timeout_s=0.5, retries=0) as drive,
    ):
        time.sleep(0.02)  # let the drive boot
        value = 0
        for _ in range(20):  # warm-up
            value = drive.read_object(INDEX, SUBINDEX)
        rtts = []
        for _ in range(samples):
            t0 = time.perf_counter()
            value = drive.read_object(INDEX, SUBINDEX)
            rtts.append(time.perf_counter() - t0)
        return rtts, value


def _summary(rtts: list[float], limit_s: float) -> dict[str, float]:
    median = statistics.median(rtts)
    p99 = _percentile(rtts, 0.99)
    return {
        "median_ms": round(median * 1e3, 4),
        "p99_ms": round(p99 * 1e3, 4),
        "median_over_limit": round(median / limit_s, 3),
        "p99_over_limit": round(p99 / limit_s, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    rtts, value = _measure(args.samples, paced=False)
    paced, _ = _measure(max(200, args.samples // 4), paced=True)
    request = encode_frame(OP_READ_OBJECT, read_object_request(1, INDEX, SUBINDEX))
    response = encode_frame(OP_RESPONSE, bytes(4) + value.to_bytes(4, "little"))
    wire_bytes = len(request) + len(response)
    limit_s = wire_bytes * BITS_PER_BYTE / BAUD
    print(
        json.dumps(
            {
                "bench": "epos4_serial_read_object_rtt",
                "baud": BAUD,
                "object": f"0x{INDEX:04X}:{SUBINDEX:02X}",
                "request_wire_bytes": len(request),
                "response_wire_bytes": len(response),
                "line_rate_limit_ms": round(limit_s * 1e3, 4),
                "pty": {"samples": len(rtts), **_summary(rtts, limit_s)},
                "pty_paced": {"samples": len(paced), **_summary(paced, limit_s)},
            }
        )
    )


if __name__ == "__main__":
    main()
