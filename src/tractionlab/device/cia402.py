"""The CiA 402 drive profile's state machine (IEC 61800-7-201), as pure functions.

The controlword (0x6040) carries a command, decoded from its bits 0-3 and 7 exactly as the
profile's command table; the drive's state is reported in the statusword (0x6041), bits 0-3, 5
and 6 (and 4, voltage enabled). :func:`transition` gives the state a command leads to, with the
transition's number in the profile's diagram::

    bit:               7            3          2           1              0
    command            fault reset  enable op  quick stop  enable voltage switch on  transitions
    shutdown           0            x          1           1              0          2, 6, 8
    switch on          0            0          1           1              1          3
    switch on + enable 0            1          1           1              1          3 + 4
    disable voltage    0            x          x           0              x          7, 9, 10, 12
    quick stop         0            x          0           1              x          7, 10, 11
    disable operation  0            0          1           1              1          5
    enable operation   0            1          1           1              1          4, 16
    fault reset        0 -> 1       x          x           x              x          15

The automatic transitions are 0 and 1 (power-up and self-test), 12 (a quick stop completed with
an option code 1-4), 13 (a fault, from any state) and 14 (the fault reaction completed). The
state names are those of ``canopen``'s ``BaseNode402`` (the enum's values compare equal to them).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum

__all__ = [
    "DriveCommand",
    "DriveState",
    "OperationMode",
    "Transition",
    "decode_controlword",
    "state_of",
    "statusword",
    "transition",
]


class DriveState(StrEnum):
    """The states of the CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class DriveCommand(StrEnum):
    """A command of the controlword (see the module docstring's table)."""

    NONE = "none"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" from OPERATION ENABLED
    ENABLE_OPERATION = "enable operation"  # also "switch on + enable operation" from READY TO SWITCH ON
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


class OperationMode(IntEnum):
    """Modes of operation (0x6060 / 0x6061) this package uses."""

    NO_MODE = 0
    CYCLIC_SYNCHRONOUS_TORQUE = 10


#: Statusword bits (0x6041).
READY_TO_SWITCH_ON_BIT = 1 << 0
SWITCHED_ON_BIT = 1 << 1
OPERATION_ENABLED_BIT = 1 << 2
FAULT_BIT = 1 << 3
VOLTAGE_ENABLED_BIT = 1 << 4
QUICK_STOP_BIT = 1 << 5  # active low: 0 while a quick stop is active
SWITCH_ON_DISABLED_BIT = 1 << 6
WARNING_BIT = 1 << 7
REMOTE_BIT = 1 << 9
TARGET_REACHED_BIT = 1 << 10
INTERNAL_LIMIT_BIT = 1 << 11

#: (mask, value) of each state in the statusword.
STATE_BITS: dict[DriveState, tuple[int, int]] = {
    DriveState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    DriveState.SWITCH_ON_DISABLED: (0x4F, 0x40),
    DriveState.READY_TO_SWITCH_ON: (0x6F, 0x21),
    DriveState.SWITCHED_ON: (0x6F, 0x23),
    DriveState.OPERATION_ENABLED: (0x6F, 0x27),
    DriveState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    DriveState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    DriveState.FAULT: (0x4F, 0x08),
}

#: The states in which the power stage is on (high voltage applied).
POWERED = frozenset(
    {
        DriveState.READY_TO_SWITCH_ON,
        DriveState.SWITCHED_ON,
        DriveState.OPERATION_ENABLED,
        DriveState.QUICK_STOP_ACTIVE,
        DriveState.FAULT_REACTION_ACTIVE,
    }
)


@dataclass(frozen=True)
class Transition:
    """Where a command leads.

    Attributes
    ----------
    state : DriveState
        The state after the command.
    numbers : tuple of int
        The profile's transition numbers taken (empty when the state does not change).
    """

    state: DriveState
    numbers: tuple[int, ...] = ()


S = DriveState
C = DriveCommand
_TABLE: dict[tuple[DriveState, DriveCommand], Transition] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): Transition(S.READY_TO_SWITCH_ON, (2,)),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): Transition(S.SWITCHED_ON, (3,)),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): Transition(S.OPERATION_ENABLED, (3, 4)),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): Transition(S.OPERATION_ENABLED, (4,)),
    (S.OPERATION_ENABLED, C.SWITCH_ON): Transition(S.SWITCHED_ON, (5,)),
    (S.SWITCHED_ON, C.SHUTDOWN): Transition(S.READY_TO_SWITCH_ON, (6,)),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): Transition(S.SWITCH_ON_DISABLED, (7,)),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): Transition(S.SWITCH_ON_DISABLED, (7,)),
    (S.OPERATION_ENABLED, C.SHUTDOWN): Transition(S.READY_TO_SWITCH_ON, (8,)),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): Transition(S.SWITCH_ON_DISABLED, (9,)),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): Transition(S.SWITCH_ON_DISABLED, (10,)),
    (S.SWITCHED_ON, C.QUICK_STOP): Transition(S.SWITCH_ON_DISABLED, (10,)),
    (S.OPERATION_ENABLED, C.QUICK_STOP): Transition(S.QUICK_STOP_ACTIVE, (11,)),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): Transition(S.SWITCH_ON_DISABLED, (12,)),
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): Transition(S.OPERATION_ENABLED, (16,)),
    (S.FAULT, C.FAULT_RESET): Transition(S.SWITCH_ON_DISABLED, (15,)),
}
del S, C


def decode_controlword(controlword: int, previous: int = 0) -> DriveCommand:
    """The command of ``controlword`` (0x6040), given the ``previous`` one (for the reset edge).

    Bit 7 rising is a fault reset; while bit 7 stays set no other command is given (every row of
    the table but the fault reset has bit 7 = 0).
    """
    cw, prev = int(controlword) & 0xFFFF, int(previous) & 0xFFFF
    if cw & 0x80:
        return DriveCommand.FAULT_RESET if not prev & 0x80 else DriveCommand.NONE
    if not cw & 0x02:
        return DriveCommand.DISABLE_VOLTAGE
    if not cw & 0x04:
        return DriveCommand.QUICK_STOP
    if not cw & 0x01:
        return DriveCommand.SHUTDOWN
    return DriveCommand.ENABLE_OPERATION if cw & 0x08 else DriveCommand.SWITCH_ON


def transition(state: DriveState, command: DriveCommand, quick_stop_option: int = 2) -> Transition:
    """The state ``command`` leads to from ``state`` (no change where the profile has no transition).

    ``quick_stop_option`` is 0x605A: transition 16 (QUICK STOP ACTIVE -> OPERATION ENABLED)
    exists only for the option codes 5-8, which stay in QUICK STOP ACTIVE after the stop.
    """
    step = _TABLE.get((DriveState(state), DriveCommand(command)))
    if step is None or (step.numbers == (16,) and not 5 <= quick_stop_option <= 8):
        return Transition(DriveState(state))
    return step


def statusword(
    state: DriveState, *, warning: bool = False, target_reached: bool = False, internal_limit: bool = False
) -> int:
    """The statusword (0x6041) of a drive in ``state``: the state's bits, voltage enabled (bit 4)
    while the power stage is on, quick stop (bit 5, active low), remote (bit 9) and the flags."""
    state = DriveState(state)
    word = STATE_BITS[state][1] | REMOTE_BIT
    if state in POWERED:
        word |= VOLTAGE_ENABLED_BIT
    if state in (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
        word |= QUICK_STOP_BIT
    if warning:
        word |= WARNING_BIT
    if target_reached:
        word |= TARGET_REACHED_BIT
    if internal_limit:
        word |= INTERNAL_LIMIT_BIT
    return word


def state_of(word: int) -> DriveState | None:
    """The state a statusword reports, or None for a word that matches no state."""
    for state, (mask, value) in STATE_BITS.items():
        if int(word) & mask == value:
            return state
    return None
