"""drivers/can_bus.py: the robot service's bus accepts only the COB-IDs its canopen network
subscribes (python-can acceptance filters: in the kernel on SocketCAN, in the CAN controller on
interfaces with hardware filters, in python-can on the virtual bus), kept in step with every
subscribe and unsubscribe, so unrelated traffic never reaches the receive path."""

from __future__ import annotations

import threading

import can

from drivers.can_bus import SupervisedNetwork, open_bus
from tests.robot_rig import wait_for


def test_only_subscribed_ids_reach_the_network(channel: str) -> None:
    errors: list[str] = []
    net = SupervisedNetwork(lambda what, exc: errors.append(what))
    net.bus = open_bus("virtual", channel, 1_000_000)
    seen: list[int] = []
    lock = threading.Lock()

    def on_frame(can_id: int, _data: bytearray, _t: float) -> None:
        with lock:
            seen.append(can_id)

    class Everything(can.Listener):  # what gets past the bus's filter at all
        def on_message_received(self, msg: can.Message) -> None:
            with lock:
                seen.append(0x10000 | msg.arbitration_id)

    net.listeners.append(Everything())  # the notifier takes its listeners at connect
    net.connect()
    sender = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        net.subscribe(0x181, on_frame)
        ids = {f["can_id"] for f in net.acceptance_filters()}
        assert 0x181 in ids and not ids & {0x123, 0x182, 0x7FF}  # (canopen's LSS: 0x7E4)
        for cob in (0x123, 0x181, 0x7FF, 0x182):
            sender.send(can.Message(arbitration_id=cob, data=b"\x01", is_extended_id=False))
        wait_for(lambda: 0x181 in seen, timeout_s=2.0, what="the subscribed frame")
        net.subscribe(0x182, on_frame)
        net.unsubscribe(0x181)
        sender.send(can.Message(arbitration_id=0x181, data=b"\x02", is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x182, data=b"\x02", is_extended_id=False))
        wait_for(lambda: 0x182 in seen, timeout_s=2.0, what="the newly subscribed frame")
        with lock:
            # 0x123, 0x7FF, the first 0x182 and the unsubscribed 0x181 never got in
            assert sorted(seen) == [0x181, 0x182, 0x10181, 0x10182], [hex(x) for x in seen]
        assert errors == []
    finally:
        sender.shutdown()
        net.disconnect()
