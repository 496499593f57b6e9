"""The event vocabulary (DESIGN.md, "Interchange formats"): one JSON form, strict input."""

from __future__ import annotations

import json
import re
import uuid
from datetime import UTC, datetime, timedelta, timezone
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from backend.domain.events import (
    DERIVED_TYPES,
    FACT_TYPES,
    ActivityObserved,
    BadEvent,
    CraneFailed,
    CranePosition,
    CraneRecovered,
    DerivedEvent,
    WorkpieceDispatched,
    WorkpieceRegistered,
    fact_from_json,
    iter_jsonl,
    parse_derived,
    parse_fact,
)
from backend.domain.timestamps import normalize

T = "2024-10-01T06:12:03.000Z"
T_LATER = "2024-10-01T06:12:04.250Z"

# Interchange objects in their canonical form: parse_fact(obj).to_json() must give them back
# exactly (no extra keys, no nulls, the canonical time text, floats as floats).
FACT_OBJECTS: dict[str, dict[str, Any]] = {
    "activity-minimal": {
        "type": "ActivityObserved",
        "time": T,
        "crane": "crane-1",
        "activity": "grasp",
        "x": 12345.0,
        "y": 6789.0,
        "z": 0.0,
    },
    "activity-full": {
        "type": "ActivityObserved",
        "id": "perception-42",
        "time": T,
        "recorded": T_LATER,
        "crane": "crane-2",
        "activity": "release",
        "x": 0.0,
        "y": 22800.0,
        "z": 1500.5,
        "confidence": 0.93,
    },
    "activity-none": {
        "type": "ActivityObserved",
        "time": T,
        "crane": "crane-1",
        "activity": "none",
        "x": 1.0,
        "y": 2.0,
        "z": 3.0,
    },
    "registered-minimal": {
        "type": "WorkpieceRegistered",
        "time": T,
        "workpiece": "WP11",
        "x": 500.0,
        "y": 600.0,
    },
    "registered-full": {
        "type": "WorkpieceRegistered",
        "time": T,
        "recorded": T_LATER,
        "workpiece": "WP11",
        "x": 500.0,
        "y": 600.0,
        "z": 0.0,
        "by": "mes-feed",
    },
    "dispatched-minimal": {"type": "WorkpieceDispatched", "time": T, "workpiece": "WP11"},
    "dispatched-full": {
        "type": "WorkpieceDispatched",
        "id": "d-1",
        "time": T,
        "workpiece": "WP11",
        "by": "shift-lead",
    },
    "failed-minimal": {"type": "CraneFailed", "time": T, "crane": "crane-1"},
    "failed-full": {
        "type": "CraneFailed",
        "time": T,
        "crane": "crane-1",
        "reason": "tongs jammed",
        "by": "operator-7",
    },
    "recovered-idle-minimal": {
        "type": "CraneRecovered",
        "time": T,
        "crane": "crane-1",
        "to": "idle",
    },
    "recovered-idle-put-down": {
        "type": "CraneRecovered",
        "time": T,
        "crane": "crane-1",
        "to": "idle",
        "x": 100.0,
        "y": 200.0,
        "reason": "put down on the floor",
        "by": "operator-7",
    },
    "recovered-holding": {
        "type": "CraneRecovered",
        "time": T,
        "crane": "crane-1",
        "to": "holding",
        "workpiece": "WP11",
    },
    "position-minimal": {
        "type": "CranePosition",
        "time": T,
        "crane": "crane-1",
        "x": 30000.0,
        "y": 11400.0,
        "z": 9000.0,
    },
    "position-full": {
        "type": "CranePosition",
        "time": T,
        "crane": "crane-1",
        "x": 30000.0,
        "y": 11400.0,
        "z": 9000.0,
        "region": "yard",
        "cameras": ["c1", "c3"],
        "residual_mm": 120.5,
        "quality": "multi_view",
    },
}

DERIVED_OBJECTS: dict[str, dict[str, Any]] = {
    "Grasp": {
        "type": "Grasp",
        "time": T,
        "crane": "crane-1",
        "workpiece": "WP11",
        "x": 12345.0,
        "y": 6789.0,
        "z": 0.0,
    },
    "Release": {
        "type": "Release",
        "time": T,
        "crane": "crane-1",
        "workpiece": "WP11",
        "x": 1.0,
        "y": 2.0,
        "z": 0.0,
        "recorded": T_LATER,
    },
    "None": {"type": "None", "time": T, "crane": "crane-1"},
    "Fail": {"type": "Fail", "time": T, "crane": "crane-2", "reason": "grasp while Holding"},
    "RecoverIdle": {"type": "RecoverIdle", "time": T, "crane": "crane-1", "workpiece": "WP3"},
    "RecoverHolding": {"type": "RecoverHolding", "time": T, "crane": "crane-1", "workpiece": "WP3"},
    "Incoming": {"type": "Incoming", "time": T, "workpiece": "WP12", "x": 10.0, "y": 20.0},
    "Outgoing": {"type": "Outgoing", "time": T, "workpiece": "WP12"},
}

FACT_CLASSES = {
    "ActivityObserved": ActivityObserved,
    "WorkpieceRegistered": WorkpieceRegistered,
    "WorkpieceDispatched": WorkpieceDispatched,
    "CraneFailed": CraneFailed,
    "CraneRecovered": CraneRecovered,
    "CranePosition": CranePosition,
}


def activity(**changes: Any) -> ActivityObserved:
    fields: dict[str, Any] = {
        "time": datetime(2024, 10, 1, 6, 12, 3, tzinfo=UTC),
        "crane": "crane-1",
        "activity": "grasp",
        "x": 12345.0,
        "y": 6789.0,
        "z": 0.0,
    }
    fields.update(changes)
    return ActivityObserved(**fields)


# --- The vocabulary ------------------------------------------------------------------------------


def test_every_fact_type_and_every_derived_type_is_in_the_tables() -> None:
    assert set(FACT_TYPES) == set(FACT_CLASSES)
    assert {obj["type"] for obj in FACT_OBJECTS.values()} == set(FACT_TYPES)
    assert set(DERIVED_TYPES) == set(DERIVED_OBJECTS)
    assert set(DERIVED_TYPES) == {
        "Grasp",
        "Release",
        "None",
        "Fail",
        "RecoverIdle",
        "RecoverHolding",
        "Incoming",
        "Outgoing",
    }
    assert not set(FACT_TYPES) & set(DERIVED_TYPES)


# --- Round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("obj", FACT_OBJECTS.values(), ids=FACT_OBJECTS.keys())
def test_fact_json_form_round_trips_exactly(obj: dict[str, Any]) -> None:
    fact = parse_fact(obj)
    assert type(fact) is FACT_CLASSES[obj["type"]]
    assert fact.to_json() == obj
    assert parse_fact(fact.to_json()) == fact
    assert fact_from_json(fact.to_json_line()) == fact


@pytest.mark.parametrize("obj", FACT_OBJECTS.values(), ids=FACT_OBJECTS.keys())
def test_fact_json_omits_absent_fields_instead_of_writing_null(obj: dict[str, Any]) -> None:
    line = parse_fact(obj).to_json_line()
    assert "null" not in line
    assert set(json.loads(line)) == set(obj)


@pytest.mark.parametrize("obj", DERIVED_OBJECTS.values(), ids=DERIVED_OBJECTS.keys())
def test_derived_json_form_round_trips_exactly(obj: dict[str, Any]) -> None:
    event = parse_derived(obj)
    assert isinstance(event, DerivedEvent)
    assert event.to_json() == obj
    assert parse_derived(json.loads(event.to_json_line())) == event


def test_the_derived_type_none_is_the_text_none_not_a_missing_value() -> None:
    event = parse_derived({"type": "None", "time": T})
    assert event.type == "None"
    assert event.to_json() == {"type": "None", "time": T}


def test_to_json_line_is_one_line_of_json() -> None:
    line = parse_fact(FACT_OBJECTS["position-full"]).to_json_line()
    assert "\n" not in line
    assert json.loads(line) == FACT_OBJECTS["position-full"]


# --- Times ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("given_time", "written"),
    [
        ("2024-10-01T06:12:03Z", "2024-10-01T06:12:03.000Z"),
        ("2024-10-01T06:12:03.000Z", "2024-10-01T06:12:03.000Z"),
        ("2024-10-01T06:12:03.123456Z", "2024-10-01T06:12:03.123Z"),
        ("2024-10-01T06:12:03.999999Z", "2024-10-01T06:12:03.999Z"),
        ("2024-10-01T08:12:03.500+02:00", "2024-10-01T06:12:03.500Z"),
        ("2024-09-30T23:12:03-07:00", "2024-10-01T06:12:03.000Z"),
    ],
    ids=[
        "no-fraction",
        "canonical",
        "microseconds-truncated",
        "truncated-not-rounded",
        "offset-to-utc",
        "negative-offset-previous-day",
    ],
)
def test_times_are_written_as_utc_milliseconds(given_time: str, written: str) -> None:
    obj = {"type": "CraneFailed", "time": given_time, "recorded": given_time, "crane": "crane-1"}
    assert parse_fact(obj).to_json() == {
        "type": "CraneFailed",
        "time": written,
        "recorded": written,
        "crane": "crane-1",
    }
    assert parse_derived({"type": "Fail", "time": given_time}).to_json()["time"] == written


@pytest.mark.parametrize(
    "naive",
    ["2024-10-01T06:12:03", "2024-10-01T06:12:03.000", datetime(2024, 10, 1, 6, 12, 3)],
    ids=["text", "text-with-ms", "datetime"],
)
def test_naive_times_are_rejected(naive: object) -> None:
    with pytest.raises(BadEvent, match=r"CraneFailed: time: .*UTC offset"):
        parse_fact({"type": "CraneFailed", "time": naive, "crane": "crane-1"})
    with pytest.raises(BadEvent, match=r"Fail: time: .*UTC offset"):
        parse_derived({"type": "Fail", "time": naive})


def test_a_naive_time_given_to_a_constructor_is_rejected() -> None:
    with pytest.raises(ValidationError, match="UTC offset"):
        activity(time=datetime(2024, 10, 1, 6, 12, 3))


@given(
    st.datetimes(  # the floor's range of times (backend.domain.timestamps), a day inside
        min_value=datetime(1970, 1, 2),
        max_value=datetime(2999, 12, 30),
        timezones=st.builds(
            timezone, st.timedeltas(min_value=timedelta(hours=-23), max_value=timedelta(hours=23))
        ),
    )
)
def test_any_aware_time_survives_the_json_round_trip(moment: datetime) -> None:
    fact = activity(time=moment, recorded=moment)
    assert fact.time == normalize(moment)
    assert fact.time.tzinfo is UTC
    back = fact_from_json(fact.to_json_line())
    assert back == fact
    assert back.event_id == fact.event_id


# --- Event ids -----------------------------------------------------------------------------------


def test_event_id_is_a_uuid_and_the_same_for_the_same_content() -> None:
    first, second = activity(), activity()
    assert first is not second
    assert first.event_id == second.event_id
    assert uuid.UUID(first.event_id).version == 5


def test_event_id_is_stable_across_versions() -> None:
    # Spooled primitives are resent after upgrades, so the recipe is part of the contract:
    # UUIDv5 in forgetrace's namespace of the compact, key-sorted JSON form without id/recorded.
    canonical = json.dumps(FACT_OBJECTS["activity-minimal"], sort_keys=True, separators=(",", ":"))
    namespace = uuid.UUID("6f1b7d0e-93a4-4c55-9a38-0d9e1c3f2b71")
    assert activity().event_id == str(uuid.uuid5(namespace, canonical))
    assert activity().event_id == "ee65fa57-a182-5465-9457-07460cc1d333"


def test_event_id_ignores_key_order_and_equivalent_spellings_of_a_time() -> None:
    obj = FACT_OBJECTS["activity-minimal"]
    reordered = dict(reversed(list(obj.items())))
    offset = {**obj, "time": "2024-10-01T08:12:03+02:00"}
    ids = {parse_fact(variant).event_id for variant in (obj, reordered, offset)}
    assert len(ids) == 1


@pytest.mark.parametrize(
    "change",
    [
        {"time": datetime(2024, 10, 1, 6, 12, 3, 1000, tzinfo=UTC)},
        {"crane": "crane-2"},
        {"activity": "release"},
        {"x": 12345.5},
        {"y": 0.0},
        {"z": 1.0},
        {"confidence": 0.5},
    ],
    ids=["time-one-ms-later", "crane", "activity", "x", "y", "z", "confidence-added"],
)
def test_event_id_differs_when_the_content_differs(change: dict[str, Any]) -> None:
    assert activity(**change).event_id != activity().event_id


def test_event_id_differs_between_types_with_the_same_fields() -> None:
    failed = parse_fact({"type": "CraneFailed", "time": T, "crane": "crane-1"})
    recovered = parse_fact({"type": "CraneRecovered", "time": T, "crane": "crane-1", "to": "idle"})
    assert failed.event_id != recovered.event_id


def test_an_explicit_id_wins() -> None:
    assert activity(id="spool-7").event_id == "spool-7"
    assert activity(id="spool-7", crane="crane-2").event_id == "spool-7"


def test_recorded_does_not_change_the_event_id() -> None:
    later = datetime(2024, 10, 1, 7, 0, tzinfo=UTC)
    assert activity(recorded=later).event_id == activity().event_id


# --- Rejections ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        (
            {"type": "CraneRecovered", "time": T, "crane": "crane-1", "to": "holding"},
            "CraneRecovered: a recovery to 'holding' must name the workpiece",
        ),
        (
            {"type": "CraneRecovered", "time": T, "crane": "crane-1", "to": "idle", "x": 1.0},
            "CraneRecovered: give both x and y of the put-down place, or neither",
        ),
        (
            {"type": "CraneRecovered", "time": T, "crane": "crane-1", "to": "idle", "y": 1.0},
            "CraneRecovered: give both x and y of the put-down place, or neither",
        ),
        (
            {"type": "CraneRecovered", "time": T, "crane": "crane-1", "to": "lowered"},
            "CraneRecovered: to: Input should be 'idle' or 'holding'",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "x": float("nan")},
            "ActivityObserved: x: Input should be a finite number",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "y": float("inf")},
            "ActivityObserved: y: Input should be a finite number",
        ),
        (
            {**FACT_OBJECTS["position-minimal"], "z": float("-inf")},
            "CranePosition: z: Input should be a finite number",
        ),
        (
            {**FACT_OBJECTS["registered-minimal"], "x": "NaN"},
            "WorkpieceRegistered: x: Input should be a finite number",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "activity": "lift"},
            "ActivityObserved: activity: Input should be 'grasp', 'release' or 'none'",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "confidence": 1.5},
            "ActivityObserved: confidence: Input should be less than or equal to 1",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "crane": ""},
            "ActivityObserved: crane: String should have at least 1 character",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "crane": "crane 1"},
            "ActivityObserved: crane: String should match pattern",
        ),
        (
            {**FACT_OBJECTS["activity-minimal"], "colour": "red"},
            "ActivityObserved: colour: Extra inputs are not permitted",
        ),
        (
            {"type": "WorkpieceDispatched", "time": T},
            "WorkpieceDispatched: workpiece: Field required",
        ),
        (
            {"type": "CraneFailed", "crane": "crane-1"},
            "CraneFailed: time: Field required",
        ),
        (
            {"type": "Teleported", "time": T, "crane": "crane-1"},
            "unknown event type 'Teleported'; expected one of ActivityObserved, ",
        ),
        ({"time": T, "crane": "crane-1"}, "unknown event type None"),
        ({}, "unknown event type None"),
        ({"type": "Grasp", "time": T}, "'Grasp' is a derived event, not a recorded fact"),
        ({"type": "None", "time": T}, "'None' is a derived event, not a recorded fact"),
        ([FACT_OBJECTS["activity-minimal"]], "expected a JSON object, got list"),
        ("ActivityObserved", "expected a JSON object, got str"),
        (None, "expected a JSON object, got NoneType"),
    ],
    ids=[
        "recovered-holding-without-workpiece",
        "recovered-x-without-y",
        "recovered-y-without-x",
        "recovered-to-unknown-state",
        "nan-coordinate",
        "infinite-coordinate",
        "negative-infinite-coordinate",
        "nan-as-text",
        "unknown-activity",
        "confidence-above-one",
        "empty-crane-id",
        "crane-id-with-space",
        "unknown-field",
        "missing-workpiece",
        "missing-time",
        "unknown-type",
        "no-type",
        "empty-object",
        "derived-grasp-as-fact",
        "derived-none-as-fact",
        "not-an-object-list",
        "not-an-object-text",
        "not-an-object-null",
    ],
)
def test_parse_fact_rejects_with_a_message_naming_the_problem(obj: Any, message: str) -> None:
    with pytest.raises(BadEvent, match=re.escape(message)):
        parse_fact(obj)


@pytest.mark.parametrize("derived", DERIVED_TYPES)
def test_every_derived_type_given_as_a_fact_is_called_derived(derived: str) -> None:
    with pytest.raises(BadEvent, match=f"'{derived}' is a derived event"):
        parse_fact({"type": derived, "time": T})


def test_constructing_an_invalid_recovery_directly_is_rejected_too() -> None:
    with pytest.raises(ValidationError, match="must name the workpiece"):
        CraneRecovered(time=datetime(2024, 10, 1, tzinfo=UTC), crane="crane-1", to="holding")


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ({"type": "ActivityObserved", "time": T}, "unknown event type 'ActivityObserved'"),
        ({"type": "grasp", "time": T}, "unknown event type 'grasp'"),
        ({"time": T}, "unknown event type None"),
        ({"type": "Grasp"}, "Grasp: time: Field required"),
        ({"type": "Grasp", "time": T, "x": float("nan")}, "Grasp: x: Input should be a finite"),
        ({"type": "Release", "time": T, "workpiece": "WP 1"}, "Release: workpiece: String"),
        ({"type": "Fail", "time": T, "speed": 3}, "Fail: speed: Extra inputs are not permitted"),
        ([], "expected a JSON object, got list"),
    ],
    ids=[
        "a-fact-type",
        "lowercase-type",
        "no-type",
        "no-time",
        "nan-coordinate",
        "bad-workpiece-id",
        "unknown-field",
        "not-an-object",
    ],
)
def test_parse_derived_rejects_with_a_message_naming_the_problem(obj: Any, message: str) -> None:
    with pytest.raises(BadEvent, match=re.escape(message)):
        parse_derived(obj)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "malformed JSON: Expecting value at column 1"),
        ('{"type": "CraneFailed", ', "malformed JSON"),
        ("[]", "expected a JSON object, got list"),
    ],
    ids=["empty", "truncated", "not-an-object"],
)
def test_fact_from_json_rejects_what_is_not_one_fact(text: str, message: str) -> None:
    with pytest.raises(BadEvent, match=re.escape(message)):
        fact_from_json(text)


def test_bad_event_is_a_value_error() -> None:
    assert issubclass(BadEvent, ValueError)


# --- JSONL ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lines", "expected"),
    [
        ([], []),
        (["", "\n", "   \t\n"], []),
        (['{"a": 1}\n'], [(1, {"a": 1})]),
        (['{"a": 1}\n', "\n", '{"b": 2}\n', "  \n"], [(1, {"a": 1}), (3, {"b": 2})]),
        (["\n", '  {"a": 1}  \n'], [(2, {"a": 1})]),
    ],
    ids=["no-lines", "only-blank-lines", "one-line", "blank-lines-skipped", "padded-line"],
)
def test_iter_jsonl_yields_objects_with_their_line_numbers(
    lines: list[str], expected: list[tuple[int, dict[str, Any]]]
) -> None:
    assert list(iter_jsonl(lines)) == expected


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (['{"a": 1}', "", '{"a": '], "line 3: malformed JSON"),
        (["{'a': 1}"], "line 1: malformed JSON: Expecting property name enclosed in double quotes"),
        (['{"a": 1}', "NaN-ish"], "line 2: malformed JSON"),
        (['{"a": 1}', "[1, 2]"], "line 2: expected a JSON object, got list"),
        (["42"], "line 1: expected a JSON object, got int"),
    ],
    ids=["truncated-object", "single-quotes", "garbage", "an-array", "a-number"],
)
def test_iter_jsonl_names_the_bad_line(lines: list[str], message: str) -> None:
    with pytest.raises(BadEvent, match=re.escape(message)):
        list(iter_jsonl(lines))


def test_iter_jsonl_yields_the_good_lines_before_the_bad_one() -> None:
    rows = iter_jsonl(iter(['{"a": 1}', "{"]))
    assert next(rows) == (1, {"a": 1})
    with pytest.raises(BadEvent, match="line 2"):
        next(rows)


def test_a_jsonl_file_of_facts_parses_line_by_line() -> None:
    text = "\n".join(json.dumps(obj) for obj in FACT_OBJECTS.values()) + "\n\n"
    facts = [parse_fact(obj) for _, obj in iter_jsonl(text.splitlines(keepends=True))]
    assert [fact.to_json() for fact in facts] == list(FACT_OBJECTS.values())


# --- Immutability --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("obj", "field"),
    [(obj, "time") for obj in FACT_OBJECTS.values()]
    + [(obj, "type") for obj in DERIVED_OBJECTS.values()],
    ids=[*FACT_OBJECTS.keys(), *DERIVED_OBJECTS.keys()],
)
def test_events_are_frozen(obj: dict[str, Any], field: str) -> None:
    event = parse_fact(obj) if obj["type"] in FACT_TYPES else parse_derived(obj)
    with pytest.raises(ValidationError, match="frozen"):
        setattr(event, field, getattr(event, field))
    assert hash(event) == hash(event.model_copy())


@pytest.mark.parametrize("number", [1700000000, 1700000000000, 0.5])
def test_a_number_is_not_a_time(number: float) -> None:
    with pytest.raises(BadEvent, match="time must be an ISO 8601 string"):
        parse_fact({"type": "WorkpieceDispatched", "time": number, "workpiece": "WP1"})


def test_the_json_form_starts_with_the_type() -> None:
    fact = parse_fact(
        {"time": "2024-10-01T06:00:00Z", "type": "WorkpieceDispatched", "workpiece": "W"}
    )
    assert next(iter(fact.to_json())) == "type"
