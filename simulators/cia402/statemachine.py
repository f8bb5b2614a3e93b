"""CiA 402 device control state machine (CiA 402-2, section "Device control").

Pure tables, no I/O: the drive simulator feeds it decoded controlword commands and reads back the
statusword bits of the state. Transition numbers are the standard's (figure "State machine"):

    0   Start                       → Not ready to switch on   (power on, automatic)
    1   Not ready to switch on      → Switch on disabled       (self test done, automatic)
    2   Switch on disabled          → Ready to switch on       (Shutdown)
    3   Ready to switch on          → Switched on              (Switch on)
    4   Switched on                 → Operation enabled        (Enable operation)
    5   Operation enabled           → Switched on              (Disable operation)
    6   Switched on                 → Ready to switch on       (Shutdown)
    7   Ready to switch on          → Switch on disabled       (Quick stop / Disable voltage)
    8   Operation enabled           → Ready to switch on       (Shutdown)
    9   Operation enabled           → Switch on disabled       (Disable voltage)
    10  Switched on                 → Switch on disabled       (Quick stop / Disable voltage)
    11  Operation enabled           → Quick stop active        (Quick stop)
    12  Quick stop active           → Switch on disabled       (ramp done with option 0-4,
                                                                or Disable voltage)
    13  any                         → Fault reaction active    (fault)
    14  Fault reaction active       → Fault                    (reaction done, automatic)
    15  Fault                       → Switch on disabled       (Fault reset, rising edge of bit 7)
    16  Quick stop active           → Operation enabled        (Enable operation, option 5-8)

"Switch on + Enable operation" (controlword 0x000F) in Ready to switch on performs 3 then 4.
A command with no entry for the current state is refused: the drive ignores it and the
statusword does not confirm (real drives behave so; the master must check the statusword).
"""

from __future__ import annotations

import enum
from typing import Final


class State402(enum.Enum):
    """Power drive states; the value is the statusword pattern of bits 0-3, 5, 6."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008

    @property
    def statusword_bits(self) -> int:
        """Bits 0-3, 5, 6 of the statusword for this state."""
        return self.value

    @classmethod
    def from_statusword(cls, statusword: int) -> State402:
        """Decode a statusword (the master's view); raises ValueError on an undefined pattern."""
        for state in cls:
            mask = 0x004F if state in _MASK_4F else 0x006F
            if statusword & mask == state.value & mask:
                return state
        raise ValueError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


_MASK_4F: Final = frozenset(
    {
        State402.NOT_READY_TO_SWITCH_ON,
        State402.SWITCH_ON_DISABLED,
        State402.FAULT_REACTION_ACTIVE,
        State402.FAULT,
    }
)

#: States in which the motor is under closed-loop control (power stage enabled).
POWERED_STATES: Final = frozenset(
    {State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE, State402.FAULT_REACTION_ACTIVE}
)


class Command(enum.Enum):
    """Device control commands encoded in controlword bits 0-3 and 7."""

    SHUTDOWN = "shutdown"  # 0xxx x110
    SWITCH_ON = "switch on"  # 0xxx 0111 (also "disable operation")
    ENABLE_OPERATION = "enable operation"  # 0xxx 1111 (also "switch on + enable operation")
    DISABLE_VOLTAGE = "disable voltage"  # 0xxx xx0x
    QUICK_STOP = "quick stop"  # 0xxx x01x
    FAULT_RESET = "fault reset"  # bit 7 set; acts on its rising edge only


# Controlword bits (CiA 402-2, object 0x6040).
CW_SWITCH_ON: Final = 1 << 0
CW_ENABLE_VOLTAGE: Final = 1 << 1
CW_QUICK_STOP: Final = 1 << 2  # active low
CW_ENABLE_OPERATION: Final = 1 << 3
CW_NEW_SET_POINT: Final = 1 << 4  # PP: new set-point; HM: homing operation start
CW_CHANGE_IMMEDIATELY: Final = 1 << 5  # PP
CW_RELATIVE: Final = 1 << 6  # PP
CW_FAULT_RESET: Final = 1 << 7
CW_HALT: Final = 1 << 8

# Statusword bits (CiA 402-2, object 0x6041) beyond the state pattern.
SW_VOLTAGE_ENABLED: Final = 1 << 4
SW_WARNING: Final = 1 << 7
SW_REMOTE: Final = 1 << 9
SW_TARGET_REACHED: Final = 1 << 10
SW_INTERNAL_LIMIT: Final = 1 << 11
SW_OMS12: Final = 1 << 12  # PP set-point acknowledge / HM homing attained / CSP target used
SW_OMS13: Final = 1 << 13  # PP, CSP following error / HM homing error


def decode_controlword(controlword: int) -> Command:
    """The device control command of a controlword (bits 0-3, 7)."""
    if not 0 <= controlword <= 0xFFFF:
        raise ValueError(f"controlword {controlword!r} is not an UNSIGNED16")
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if not controlword & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if controlword & CW_ENABLE_OPERATION:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


S = State402
C = Command

#: (state, command) → (next state, transition number). Transition 0 means "command accepted,
#: already in that state" (no transition). Missing keys are refused commands.
TRANSITIONS: Final[dict[tuple[State402, Command], tuple[State402, int]]] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 2),
    (S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 0),
    (S.SWITCH_ON_DISABLED, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 0),
    (S.READY_TO_SWITCH_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 0),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): (S.SWITCHED_ON, 3),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 3),  # 3 then 4
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 7),
    (S.SWITCHED_ON, C.SWITCH_ON): (S.SWITCHED_ON, 0),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 4),
    (S.SWITCHED_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 6),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 0),
    (S.OPERATION_ENABLED, C.SWITCH_ON): (S.SWITCHED_ON, 5),
    (S.OPERATION_ENABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 9),
    (S.OPERATION_ENABLED, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, 0),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 12),
    # 16 is allowed only when the quick stop option code is 5..8; the drive checks that.
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 16),
    (S.FAULT, C.FAULT_RESET): (S.SWITCH_ON_DISABLED, 15),
}

del S, C


def next_state(state: State402, command: Command) -> tuple[State402, int] | None:
    """The transition a command asks for in a state, or None if the drive must refuse it."""
    return TRANSITIONS.get((state, command))
