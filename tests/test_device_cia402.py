"""The CiA 402 state machine as pure functions: the command table, every transition, the statusword."""

from __future__ import annotations

import itertools

import pytest

pytest.importorskip("canopen")
from canopen.profiles.p402 import State402

from tractionlab.device.cia402 import (
    DriveCommand,
    DriveState,
    decode_controlword,
    state_of,
    statusword,
    transition,
)

S, C = DriveState, DriveCommand

#: Every transition of the profile's diagram driven by a command: (from, command, to, numbers).
TRANSITIONS = [
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON, (2,)),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON, S.SWITCHED_ON, (3,)),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION, S.OPERATION_ENABLED, (3, 4)),
    (S.SWITCHED_ON, C.ENABLE_OPERATION, S.OPERATION_ENABLED, (4,)),
    (S.OPERATION_ENABLED, C.SWITCH_ON, S.SWITCHED_ON, (5,)),
    (S.SWITCHED_ON, C.SHUTDOWN, S.READY_TO_SWITCH_ON, (6,)),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, (7,)),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED, (7,)),
    (S.OPERATION_ENABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON, (8,)),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, (9,)),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, (10,)),
    (S.SWITCHED_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED, (10,)),
    (S.OPERATION_ENABLED, C.QUICK_STOP, S.QUICK_STOP_ACTIVE, (11,)),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, (12,)),
    (S.FAULT, C.FAULT_RESET, S.SWITCH_ON_DISABLED, (15,)),
]


@pytest.mark.parametrize(("start", "command", "end", "numbers"), TRANSITIONS)
def test_each_commanded_transition(start, command, end, numbers):
    step = transition(start, command)
    assert step.state is end
    assert step.numbers == numbers


def test_no_other_command_changes_the_state():
    listed = {(a, c) for a, c, _, _ in TRANSITIONS} | {(S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION)}
    for state, command in itertools.product(DriveState, DriveCommand):
        if (state, command) not in listed:
            assert transition(state, command) == transition(state, DriveCommand.NONE)
            assert transition(state, command).state is state, (state, command)


def test_transition_16_only_for_the_option_codes_that_stay_in_quick_stop():
    for option in range(-1, 10):
        step = transition(S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, quick_stop_option=option)
        assert step.state is (S.OPERATION_ENABLED if 5 <= option <= 8 else S.QUICK_STOP_ACTIVE)


@pytest.mark.parametrize(
    ("word", "previous", "command"),
    [
        (0x0006, 0, C.SHUTDOWN),
        (0x000E, 0, C.SHUTDOWN),  # bit 3 is "x" for shutdown
        (0x0007, 0, C.SWITCH_ON),
        (0x000F, 0, C.ENABLE_OPERATION),
        (0x0000, 0, C.DISABLE_VOLTAGE),
        (0x000D, 0, C.DISABLE_VOLTAGE),  # bit 1 = 0, whatever the others
        (0x0002, 0, C.QUICK_STOP),
        (0x000B, 0, C.QUICK_STOP),  # bit 2 = 0 with bit 1 = 1
        (0x0080, 0x0000, C.FAULT_RESET),  # the rising edge of bit 7
        (0x0080, 0x0080, C.NONE),  # held: no command
        (0x008F, 0x0080, C.NONE),
        (0x010F, 0, C.ENABLE_OPERATION),  # bits above 7 (halt, manufacturer) do not change the command
    ],
)
def test_controlword_table(word, previous, command):
    assert decode_controlword(word, previous) is command


def test_basenode402_commands_decode_to_their_transitions():
    """canopen's BaseNode402 transition table, read with our decoder, leads where it says."""
    for (start, end), word in State402.TRANSITIONTABLE.items():
        if start in ("START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE"):
            continue  # automatic transitions (0, 1, 14): no command
        command = decode_controlword(word, 0)
        assert transition(DriveState(start), command, quick_stop_option=5).state == end, (start, end, hex(word))


@pytest.mark.parametrize("state", list(DriveState))
def test_statusword_reports_the_state_as_the_profile_and_canopen_read_it(state):
    for flags in itertools.product([False, True], repeat=3):
        word = statusword(state, warning=flags[0], target_reached=flags[1], internal_limit=flags[2])
        assert state_of(word) is state
        mask, bits = State402.SW_MASK[str(state)]
        assert word & mask == bits
        assert bool(word & 0x80) == flags[0] and bool(word & 0x800) == flags[2]
        assert word & 0x200  # remote
    on = state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
    assert bool(statusword(state) & 0x10) == (on or state is S.FAULT_REACTION_ACTIVE)
    assert bool(statusword(state) & 0x20) == (state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED))


def test_a_word_of_no_state():
    assert state_of(0x0001) is None  # ready to switch on without its bit 5 and 6 pattern
