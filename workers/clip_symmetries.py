"""The turns of a view clip that do not change what it shows, for the classifier's test time.

Training turns every clip both ways (``training.activity_train``: a horizontal flip, and with
probability 0.5 the clip played backwards with grasp and release swapped), so the network should
say the same of a clip and of its turns; ``workers.activity.OnnxActivityClassifier`` averages
its probabilities over the turns it is given. No imports beyond the standard library: the
command line reads the default when it builds its options.
"""

from __future__ import annotations

SYMMETRIES: tuple[str, ...] = ("mirror", "reverse")
"""What a clip may be turned by at test time without changing its truth, as training turned it:
``mirror`` flips it left to right (the arm tips swap); ``reverse`` plays it backwards, which
turns a grasp into a release and back. The classifier averages its probabilities over every
combination of the symmetries it is given (``OnnxActivityClassifier(symmetries=...)``)."""
DEFAULT_SYMMETRIES: tuple[str, ...] = ()
"""The pipeline's: none. Averaged with its mirror image, the shipped classifier called more of
the validation days' clips right (handling, seeds 211 and 212), but end to end, on the 2-hour
validation days, the few stands it then called otherwise were near ties that went both ways,
and the sum was worse: more Fails on seed 1003, lower EDA on seed 1004 (``models/activity.md``).
The option stays for measuring a classifier."""


def parse_symmetries(text: str) -> tuple[str, ...]:
    """``mirror``, ``reverse``, ``mirror,reverse`` or ``none``; raises ValueError naming what is
    not one of them."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    if names == ["none"]:
        return ()
    unknown = [name for name in names if name not in SYMMETRIES]
    if unknown or not names:
        raise ValueError(
            f"symmetries {text!r}: use none or any of {', '.join(SYMMETRIES)}, comma-separated"
        )
    return tuple(name for name in SYMMETRIES if name in names)


def format_symmetries(symmetries: tuple[str, ...]) -> str:
    """What ``parse_symmetries`` reads back: the names comma-separated, or ``none``."""
    return ",".join(symmetries) or "none"
