"""CiA 402 (IEC 61800-7-201) device state machine: statusword decoding, controlword commands and
a planner that finds the next command towards a wanted state.

The transition numbers in the comments are the standard's (figure "state machine of the
device control"). The planner never issues a fault reset by itself: leaving FAULT needs an
explicit clear (DESIGN.md safety 7), and it never goes from QUICK STOP ACTIVE back to OPERATION
ENABLED (transition 16), so a stopped drive always passes through SWITCH ON DISABLED first.
"""

from __future__ import annotations

from enum import Enum, IntEnum


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"


# (mask, value) of the statusword per state, bits 0-3, 5, 6.
_SW_PATTERNS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


class StatusBit(IntEnum):
    READY_TO_SWITCH_ON = 0
    SWITCHED_ON = 1
    OPERATION_ENABLED = 2
    FAULT = 3
    VOLTAGE_ENABLED = 4
    QUICK_STOP = 5  # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 6
    WARNING = 7
    REMOTE = 9
    TARGET_REACHED = 10
    INTERNAL_LIMIT = 11
    OP_SPECIFIC_12 = 12  # PP set-point ack, HM homing attained, CSP target ignored
    OP_SPECIFIC_13 = 13  # PP/CSP following error, HM homing error


class Controlword(IntEnum):
    """Device-control commands (controlword bits 0-3 and 7)."""

    SHUTDOWN = 0x0006  # transitions 2, 6, 8
    SWITCH_ON = 0x0007  # transition 3 (and 5: disable operation)
    DISABLE_VOLTAGE = 0x0000  # transitions 7, 9, 10, 12
    QUICK_STOP = 0x0002  # transitions 7, 10, 11
    DISABLE_OPERATION = 0x0007  # transition 5
    ENABLE_OPERATION = 0x000F  # transition 4
    FAULT_RESET = 0x0080  # transition 15 (rising edge of bit 7)


CW_NEW_SETPOINT = 1 << 4  # PP: new set-point; HM: homing operation start
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_RELATIVE = 1 << 6
CW_HALT = 1 << 8


class Mode(IntEnum):
    """Modes of operation (0x6060 / 0x6061) used here."""

    NONE = 0
    PROFILE_POSITION = 1
    HOMING = 6
    CYCLIC_SYNC_POSITION = 8


def decode_state(statusword: int) -> State:
    """The 402 state shown by ``statusword``; an impossible pattern raises ValueError."""
    if not 0 <= statusword <= 0xFFFF:
        raise ValueError(f"statusword {statusword!r} is not a 16-bit value")
    for mask, value, state in _SW_PATTERNS:
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def bit(statusword: int, b: StatusBit) -> bool:
    return bool(statusword >> int(b) & 1)


class TransitionRefusedError(ValueError):
    """The planner will not move the drive from ``current`` towards ``wanted`` by itself."""


def next_command(current: State, wanted: State) -> Controlword | None:
    """The controlword that takes the drive one step from ``current`` towards ``wanted``.

    ``wanted`` is one of SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON,
    OPERATION_ENABLED. Returns None when already there. Raises TransitionRefusedError from FAULT and
    FAULT REACTION ACTIVE (an explicit fault reset is the caller's decision) and from QUICK STOP
    ACTIVE towards an enabled state (transition 16 is never used).
    """
    if current == wanted:
        return None
    if current in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        raise TransitionRefusedError(
            f"drive is in {current.value}; clear the fault explicitly first"
        )
    if current is State.NOT_READY_TO_SWITCH_ON:
        raise TransitionRefusedError("drive is still initialising (not ready to switch on)")
    if wanted is State.SWITCH_ON_DISABLED:
        return Controlword.DISABLE_VOLTAGE  # 7, 9, 10, 12
    if current is State.QUICK_STOP_ACTIVE:
        raise TransitionRefusedError(
            "drive is in quick stop active; it must reach switch on disabled"
        )
    ladder = (
        State.SWITCH_ON_DISABLED,
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
    )
    if wanted not in ladder:
        raise TransitionRefusedError(f"{wanted.value} is not a state the planner drives to")
    i, j = ladder.index(current), ladder.index(wanted)
    if j > i:
        return (
            Controlword.SHUTDOWN,  # 2: switch on disabled -> ready to switch on
            Controlword.SWITCH_ON,  # 3: ready -> switched on
            Controlword.ENABLE_OPERATION,  # 4: switched on -> operation enabled
        )[i]
    # Going down the ladder.
    if current is State.OPERATION_ENABLED and wanted is State.SWITCHED_ON:
        return Controlword.DISABLE_OPERATION  # 5
    return Controlword.SHUTDOWN  # 6 (switched on -> ready) and 8 (op enabled -> ready)
