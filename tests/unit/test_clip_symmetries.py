"""Naming the classifier's test-time symmetries (workers.clip_symmetries)."""

from __future__ import annotations

import pytest

from workers.clip_symmetries import (
    DEFAULT_SYMMETRIES,
    SYMMETRIES,
    format_symmetries,
    parse_symmetries,
)


def test_symmetries_are_named_in_any_order_and_come_back_in_one() -> None:
    assert parse_symmetries("reverse, mirror") == ("mirror", "reverse")
    assert parse_symmetries("mirror") == ("mirror",)
    assert parse_symmetries("none") == ()


def test_the_pipelines_default_is_among_them_and_reads_back() -> None:
    assert set(DEFAULT_SYMMETRIES) <= set(SYMMETRIES)
    assert parse_symmetries(format_symmetries(DEFAULT_SYMMETRIES)) == DEFAULT_SYMMETRIES


def test_written_out_they_read_back() -> None:
    for symmetries in [(), ("mirror",), ("reverse",), ("mirror", "reverse")]:
        assert parse_symmetries(format_symmetries(symmetries)) == symmetries


@pytest.mark.parametrize("text", ["", "upside", "mirror,upside", "none,mirror"])
def test_anything_else_is_refused_by_what_was_written(text: str) -> None:
    with pytest.raises(ValueError, match=f"symmetries '{text}': use none or any of mirror"):
        parse_symmetries(text)
