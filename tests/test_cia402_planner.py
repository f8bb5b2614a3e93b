"""The master's CiA 402 planner: statusword decoding and the next controlword."""

from __future__ import annotations

import pytest

from drivers.cia402 import Controlword, State, TransitionRefusedError, decode_state, next_command


@pytest.mark.parametrize(
    ("sw", "state"),
    [
        (0x0000, State.NOT_READY_TO_SWITCH_ON),
        (0x0250, State.SWITCH_ON_DISABLED),
        (0x0231, State.READY_TO_SWITCH_ON),
        (0x0233, State.SWITCHED_ON),
        (0x0237, State.OPERATION_ENABLED),
        (0x0217, State.QUICK_STOP_ACTIVE),
        (0x021F, State.FAULT_REACTION_ACTIVE),
        (0x0218, State.FAULT),
    ],
)
def test_decode(sw: int, state: State) -> None:
    assert decode_state(sw) is state


def test_decode_rejects_impossible() -> None:
    with pytest.raises(ValueError, match="0x0001"):
        decode_state(0x0001)
    with pytest.raises(ValueError, match="16-bit"):
        decode_state(0x10000)


def test_enable_ladder() -> None:
    path = []
    s = State.SWITCH_ON_DISABLED
    step = {
        Controlword.SHUTDOWN: State.READY_TO_SWITCH_ON,
        Controlword.SWITCH_ON: State.SWITCHED_ON,
        Controlword.ENABLE_OPERATION: State.OPERATION_ENABLED,
    }
    while (cmd := next_command(s, State.OPERATION_ENABLED)) is not None:
        path.append(cmd)
        s = step[cmd]
    assert path == [Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION]


def test_never_resets_fault_nor_reenables_from_quick_stop() -> None:
    for st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        with pytest.raises(TransitionRefusedError, match="clear the fault"):
            next_command(st, State.OPERATION_ENABLED)
    with pytest.raises(TransitionRefusedError, match="quick stop"):
        next_command(State.QUICK_STOP_ACTIVE, State.OPERATION_ENABLED)
    assert (
        next_command(State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)
        is Controlword.DISABLE_VOLTAGE
    )


def test_down_the_ladder() -> None:
    assert next_command(State.OPERATION_ENABLED, State.SWITCHED_ON) is Controlword.DISABLE_OPERATION
    assert (
        next_command(State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED)
        is Controlword.DISABLE_VOLTAGE
    )
    assert next_command(State.SWITCHED_ON, State.READY_TO_SWITCH_ON) is Controlword.SHUTDOWN
