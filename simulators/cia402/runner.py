"""Run simulated drives until SIGINT/SIGTERM (or a stop event): one process standing in for the
drives of a robot, e.g. on ``vcan0`` for the hardware-in-loop tests."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Mapping, Sequence
from types import FrameType
from typing import Any

from simulators.cia402.drive import SimBus, SimDrive, SimDriveError, SimDriveRunner

logger = logging.getLogger(__name__)


def run_drives(
    node_ids: Sequence[int],
    interface: str,
    channel: str,
    *,
    bus_kwargs: Mapping[str, Any] | None = None,
    rate_hz: float = 500.0,
    seed: int = 0,
    encoder_noise_counts: float = 0.0,
    position_counts: Sequence[float] | None = None,
    stop_event: threading.Event | None = None,
) -> None:
    """Run one simulated drive per node id (all on one shared :class:`SimBus`) until stopped.

    Blocks until SIGINT or SIGTERM (handlers installed only when called from the main thread)
    or until ``stop_event`` is set. Drive ``k`` uses seed ``seed + k`` and starts at true motor
    position ``position_counts[k]`` (default 0).
    """
    if not node_ids:
        raise SimDriveError("no node ids given")
    if len(set(node_ids)) != len(node_ids):
        raise SimDriveError(f"duplicate node ids in {list(node_ids)}")
    if position_counts is not None and len(position_counts) != len(node_ids):
        raise SimDriveError(
            f"position_counts has {len(position_counts)} values for {len(node_ids)} node ids"
        )
    starts = list(position_counts) if position_counts is not None else [0.0] * len(node_ids)
    stop = stop_event if stop_event is not None else threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        logger.info("signal %d: stopping simulated drives", signum)
        stop.set()

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, _on_signal)
    try:
        with contextlib.ExitStack() as stack:
            bus = stack.enter_context(
                SimBus(interface=interface, channel=channel, bus_kwargs=bus_kwargs)
            )
            drives = [
                stack.enter_context(
                    SimDrive(
                        node_id,
                        bus=bus,
                        seed=seed + k,
                        encoder_noise_counts=encoder_noise_counts,
                        position_counts=starts[k],
                    )
                )
                for k, node_id in enumerate(node_ids)
            ]
            stack.enter_context(SimDriveRunner(drives, rate_hz=rate_hz))
            logger.info(
                "simulated drives %s on %s/%s at %.0f Hz",
                list(node_ids),
                interface,
                channel,
                rate_hz,
            )
            stop.wait()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def run_drive(node_id: int, interface: str, channel: str, **kwargs: Any) -> None:
    """Run one simulated drive until SIGINT/SIGTERM; see :func:`run_drives`."""
    run_drives([node_id], interface, channel, **kwargs)
