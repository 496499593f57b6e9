"""When a command is stale (backend/domain/commands.py): which derived events since ``based_on``
change what a command relies on."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from backend.domain.commands import CommandFact, changes, subjects_of
from backend.domain.events import (
    CraneFailed,
    CraneRecovered,
    DerivedEvent,
    DerivedType,
    WorkpieceDispatched,
    WorkpieceRegistered,
)

T = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
RECOVER_C1_HOLDING_WP14 = CraneRecovered(time=T, crane="crane-1", to="holding", workpiece="WP14")


def event(
    kind: DerivedType, crane: str | None = None, workpiece: str | None = None
) -> DerivedEvent:
    return DerivedEvent(type=kind, time=T, crane=crane, workpiece=workpiece)


R = RECOVER_C1_HOLDING_WP14
REGISTER_WP9 = WorkpieceRegistered(time=T, workpiece="WP9", x=1.0, y=1.0)
DISPATCH_WP9 = WorkpieceDispatched(time=T, workpiece="WP9")
FAIL_C2 = CraneFailed(time=T, crane="crane-2")
RECOVER_C1_IDLE = CraneRecovered(time=T, crane="crane-1", to="idle")

# fmt: off
CASES: list[tuple[str, CommandFact, DerivedEvent, bool]] = [
    ("a Fail of the crane recovered", R, event("Fail", "crane-1"), True),
    ("another crane grasping the piece", R, event("Grasp", "crane-2", "WP14"), True),
    ("another crane's own business", R, event("Release", "crane-2", "WP3"), False),
    ("the crane stopping, nothing more", R, event("None", "crane-1"), False),
    ("a registration of that id", REGISTER_WP9, event("Incoming", None, "WP9"), True),
    ("the piece to dispatch released", DISPATCH_WP9, event("Release", "crane-2", "WP9"), True),
    ("the crane to fail recovered", FAIL_C2, event("RecoverIdle", "crane-2"), True),
    ("an idle recovery names no piece", RECOVER_C1_IDLE, event("Grasp", "crane-2", "WP14"), False),
]
# fmt: on


@pytest.mark.parametrize(("case", "command", "derived", "stale"), CASES, ids=[c[0] for c in CASES])
def test_a_command_is_stale_when_a_state_change_names_one_of_its_subjects(
    case: str, command: CommandFact, derived: DerivedEvent, stale: bool
) -> None:
    assert bool(changes([derived], subjects_of(command))) is stale


def test_no_events_no_changes() -> None:
    assert changes([], subjects_of(RECOVER_C1_HOLDING_WP14)) == []
