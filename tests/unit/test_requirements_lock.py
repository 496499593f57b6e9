"""requirements.lock: every Python package the project installs, at one exact version.

The twin's videos are decoded and the models run by packages whose releases change what they
compute (a decoder's rounding, a kernel's summation order), so a figure measured on one machine
reproduces on a fresh one only with the same releases. The Makefile installs against the lock;
these tests keep the lock whole: each dependency pyproject.toml names is pinned there, once,
to a version the requirement accepts.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]


def declared() -> list[Requirement]:
    """Every requirement of pyproject.toml: the dependencies and each optional group."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    lines = list(project["dependencies"])
    for group in project["optional-dependencies"].values():
        lines.extend(group)
    return [Requirement(line) for line in lines]


def pinned() -> dict[str, list[Version]]:
    """The lock's versions by canonical package name (a list, to catch a name pinned twice)."""
    found: dict[str, list[Version]] = {}
    for number, raw in enumerate(
        (ROOT / "requirements.lock").read_text(encoding="utf-8").splitlines(), 1
    ):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        name, separator, version = line.partition("==")
        assert separator, f"requirements.lock:{number}: {line!r} is not NAME==VERSION"
        found.setdefault(canonicalize_name(name), []).append(Version(version))
    return found


def test_every_declared_dependency_is_pinned_once_to_a_version_it_accepts() -> None:
    lock = pinned()
    for requirement in declared():
        versions = lock.get(canonicalize_name(requirement.name))
        assert versions, f"{requirement.name} is in pyproject.toml but not in requirements.lock"
        assert len(versions) == 1, f"{requirement.name} is pinned {len(versions)} times"
        assert requirement.specifier.contains(versions[0], prereleases=True), (
            f"requirements.lock pins {requirement.name}=={versions[0]}, "
            f"which pyproject.toml's {requirement} does not accept"
        )


def test_no_package_is_pinned_twice() -> None:
    twice = {name: versions for name, versions in pinned().items() if len(versions) > 1}
    assert not twice, f"pinned more than once: {twice}"


def test_the_project_itself_is_not_pinned() -> None:
    # pip freeze writes the editable checkout as a line of its own; pinned, it would fight
    # the checkout being installed
    assert "forgetrace" not in pinned()
