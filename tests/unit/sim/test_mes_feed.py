"""A twin run's MES feed: registrations and dispatches from the truth, never perception's facts."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.mes_feed import FeedError, mes_facts

LINES = [
    '{"type": "WorkpieceRegistered", "time": "2024-10-01T06:02:21.000Z", "workpiece": "WP11",'
    ' "x": 25000.0, "y": 13000.0, "recorded": "2024-10-01T06:02:22.000Z"}',
    '{"type": "ActivityObserved", "time": "2024-10-01T06:06:03.000Z", "crane": "crane-1",'
    ' "activity": "grasp", "x": 25000.0, "y": 13000.0, "z": 180.0}',
    '{"type": "CranePosition", "time": "2024-10-01T06:06:04.000Z", "crane": "crane-1",'
    ' "x": 25000.0, "y": 13000.0, "z": 400.0}',
    "",
    '{"type": "WorkpieceDispatched", "time": "2024-10-01T09:00:00.000Z", "workpiece": "WP11"}',
]


def test_the_feed_is_what_an_mes_sends_without_recorded(tmp_path: Path) -> None:
    path = tmp_path / "facts.jsonl"
    path.write_text("\n".join(LINES) + "\n")
    feed = mes_facts(path)
    assert [f.type for f in feed] == ["WorkpieceRegistered", "WorkpieceDispatched"]
    assert all(f.recorded is None for f in feed)


def test_a_bad_line_is_named_with_its_file_and_number(tmp_path: Path) -> None:
    path = tmp_path / "facts.jsonl"
    path.write_text(LINES[0] + "\n" + '{"type": "WorkpieceRegistered", "time": "soon"}\n')
    with pytest.raises(FeedError, match=rf"{path}: line 2"):
        mes_facts(path)


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(FeedError, match="no such file"):
        mes_facts(tmp_path / "facts.jsonl")
