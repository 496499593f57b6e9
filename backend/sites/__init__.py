"""Site files on disk: the loader (the I/O edge of ``backend.domain.site``) and the default site."""

from __future__ import annotations

from functools import cache
from importlib import resources
from pathlib import Path

from backend.domain.site import Site, SiteError, parse_site

DEFAULT_SITE_NAME = "paper-shop.yaml"


def load_site(path: str | Path) -> Site:
    """Read and validate a site file; ``SiteError`` names the file, line, field and problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SiteError(f"{path}: cannot read site file: {exc.strerror}") from exc
    return parse_site(text, source=str(path))


@cache
def default_site() -> Site:
    """The paper's shop (DESIGN.md, 'Units and frames'), shipped with the package."""
    text = resources.files(__package__).joinpath(DEFAULT_SITE_NAME).read_text(encoding="utf-8")
    return parse_site(text, source=DEFAULT_SITE_NAME)
