"""A python-can bus from config, wrapped in a canopen network that reports every failure.

canopen's ``MessageListener`` logs and swallows exceptions raised in subscriber callbacks, and
python-can's ``Notifier`` kills its receive thread on a bus error unless a listener handles it.
Either would leave the robot moving blind, so :class:`SupervisedNetwork` turns both into a call of
``on_error`` (the robot service sends the robot to FAULT from there; DESIGN.md safety 14).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import can
import canopen

log = logging.getLogger(__name__)

ErrorHandler = Callable[[str, BaseException], None]


class _ReceiveErrorListener(can.Listener):
    """Handles exceptions of the notifier's receive thread (``bus.recv`` raising)."""

    def __init__(self, on_error: ErrorHandler) -> None:
        self._on_error = on_error

    def on_message_received(self, msg: can.Message) -> None:
        return None

    def on_error(self, exc: Exception) -> None:
        self._on_error("can receive thread", exc)

    def stop(self) -> None:
        return None


class SupervisedNetwork(canopen.Network):
    """canopen network whose callback and receive-thread exceptions reach ``on_error``.

    With ``accept_only_subscribed`` (the default) the bus's acceptance filter is kept equal to
    the COB-IDs subscribed on this network (the configured nodes' SDO responses, EMCY,
    heartbeats and TPDOs, as canopen and the drives subscribe them): on SocketCAN and on
    interfaces with hardware filters, frames nobody here listens to (other devices, unrelated
    traffic) are dropped by the kernel or the CAN controller and never wake the receive thread.
    canopen would ignore them anyway, after the receive thread had parsed each one.
    """

    def __init__(self, on_error: ErrorHandler, accept_only_subscribed: bool = True) -> None:
        self.accept_only_subscribed = accept_only_subscribed
        self._filters_live = False  # (canopen's __init__ subscribes already)
        super().__init__()
        self._on_error = on_error
        self.listeners.append(_ReceiveErrorListener(on_error))  # type: ignore[arg-type]

    def connect(self, *args: Any, **kwargs: Any) -> SupervisedNetwork:
        self._filters_live = True
        self._apply_filters()  # before the receive thread starts, where the bus is given
        super().connect(*args, **kwargs)
        self._apply_filters()
        return self

    def disconnect(self) -> None:
        self._filters_live = False  # the bus is shut down: no filter to keep any more
        super().disconnect()

    def subscribe(self, can_id: int, callback: Any) -> None:
        super().subscribe(can_id, callback)
        self._apply_filters()

    def unsubscribe(self, can_id: int, callback: Any = None) -> None:
        super().unsubscribe(can_id, callback)
        self._apply_filters()

    def acceptance_filters(self) -> list[can.typechecking.CanFilter]:
        """python-can ``can_filters`` for exactly the subscribed (11-bit) COB-IDs."""
        return [
            can.typechecking.CanFilter(can_id=cob, can_mask=0x7FF, extended=False)
            for cob in sorted(self.subscribers)
            if 0 <= cob <= 0x7FF
        ]

    def _apply_filters(self) -> None:
        if self.accept_only_subscribed and self._filters_live and self.bus is not None:
            self.bus.set_filters(self.acceptance_filters())

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            super().notify(can_id, data, timestamp)
        except Exception as exc:
            log.exception("callback for CAN id 0x%03X failed", can_id)
            self._on_error(f"callback for CAN id 0x{can_id:03X}", exc)


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """Open a python-can bus by interface name (imported only when chosen, by python-can)."""
    kwargs: dict[str, Any] = {}
    if interface not in ("virtual", "socketcan", "udp_multicast", "socketcand"):
        kwargs["bitrate"] = bitrate
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
    return can.Bus(interface=interface, channel=channel, **kwargs)


def open_network(
    interface: str, channel: str, bitrate: int, on_error: ErrorHandler
) -> SupervisedNetwork:
    """A connected :class:`SupervisedNetwork` on a new bus; ``disconnect()`` closes both."""
    net = SupervisedNetwork(on_error)
    net.bus = open_bus(interface, channel, bitrate)
    net.connect()
    return net
