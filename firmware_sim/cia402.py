"""The device side of the CiA 402 drive state machine: pure functions, no I/O.

Transitions follow CiA 402 (IEC 61800-7-201) figure "state machine", numbers in comments.
Quick stop decelerates on the quick stop ramp (0x6085); what follows is 0x605A, the quick
stop option code: 2 (the default in config/drives.yaml) ends in SWITCH ON DISABLED once the
motor stands (12), and "enable operation" cannot leave QUICK STOP ACTIVE; 6 stays in QUICK
STOP ACTIVE, which "enable operation" (16) leaves. The fault reaction decelerates on the
quick stop ramp and then enters FAULT (14).
"""

from __future__ import annotations

from enum import Enum

from drivers.cia402 import (
    CW_FAULT_RESET,
    STATE_BITS,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_WARNING,
    State,
)


class Command(Enum):
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" (same bits)
    ENABLE_OPERATION = "enable operation"  # also "switch on + enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"
    NONE = "none"  # bit 7 held high without an edge: no command


def decode_command(controlword: int, previous: int) -> Command:
    """The command a controlword gives, given the previous one (fault reset is an edge)."""
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET if not previous & CW_FAULT_RESET else Command.NONE
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command.QUICK_STOP
    if not controlword & 0x01:
        return Command.SHUTDOWN
    if not controlword & 0x08:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


_S = State
_C = Command
# (state, command) -> next state; pairs not listed leave the state unchanged.
TRANSITIONS: dict[tuple[State, Command], State] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): _S.SWITCHED_ON,  # 5 (disable operation)
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 16 (option 5-8)
    (_S.FAULT, _C.FAULT_RESET): _S.SWITCH_ON_DISABLED,  # 15
}


def _stays_in_quick_stop(option: int) -> bool:
    """CiA 402: option codes 5-8 stay in QUICK STOP ACTIVE, 1-4 end in SWITCH ON DISABLED."""
    return 5 <= option <= 8


def next_state(state: State, command: Command, quick_stop_option: int = 6) -> State:
    """The state after a controlword command (FAULT REACTION ACTIVE ignores every command).

    Transition 16 (QUICK STOP ACTIVE -> OPERATION ENABLED) exists only for quick stop
    option codes 5-8."""
    if state is State.NOT_READY_TO_SWITCH_ON:
        return state  # leaves only through initialisation (transition 1, automatic)
    if (
        state is State.QUICK_STOP_ACTIVE
        and command is Command.ENABLE_OPERATION
        and not _stays_in_quick_stop(quick_stop_option)
    ):
        return state
    return TRANSITIONS.get((state, command), state)


def on_quick_stop_done(state: State, quick_stop_option: int) -> State:
    """Transition 12 (automatic): the quick stop ramp ended (the motor stands) and the option
    code is 1-4."""
    if state is State.QUICK_STOP_ACTIVE and not _stays_in_quick_stop(quick_stop_option):
        return State.SWITCH_ON_DISABLED
    return state


def after_initialisation() -> State:
    """Transitions 0 + 1: power on, self test done."""
    return State.SWITCH_ON_DISABLED


def on_fault(state: State) -> State:
    """Transition 13: a fault in any state starts the fault reaction (a FAULT stays FAULT)."""
    if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        return state
    return State.FAULT_REACTION_ACTIVE


def on_fault_reaction_done(state: State) -> State:
    """Transition 14: the fault reaction finished (the motor stands)."""
    return State.FAULT if state is State.FAULT_REACTION_ACTIVE else state


def is_enabled(state: State) -> bool:
    """The power stage drives the motor (targets followed or a ramp running)."""
    return state in (
        State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE,
        State.FAULT_REACTION_ACTIVE,
    )


def statusword(
    state: State,
    *,
    target_reached: bool = False,
    internal_limit: bool = False,
    warning: bool = False,
    remote: bool = True,
) -> int:
    """The statusword a drive in `state` shows."""
    sw = STATE_BITS[state]
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if internal_limit:
        sw |= SW_INTERNAL_LIMIT
    if warning:
        sw |= SW_WARNING
    return sw
