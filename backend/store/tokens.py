"""API tokens: the bearer secrets that workers present to the ingest API.

A token is a name (who holds it: ``site-1-perception``), the scopes it grants (``ingest`` to
post facts and telemetry, ``export`` to download reports, ``metrics`` for a Prometheus
scraper) and a secret: 32 random bytes, URL-safe base64, behind the prefix ``ftk_`` so that a
person or a secret scanner recognises one in a log or a commit. Only the secret's SHA-256 is
stored: it is shown once, when the token is created, and a copy of the database does not
reveal it. A presented secret is hashed and looked
up by that hash; the secret has 256 bits of entropy, so the hash alone is as good as a password
hash would be and the lookup needs no constant-time comparison.

Revoking sets ``revoked_ms`` and keeps the row: a name is never reused, so "who could write to
the log, and until when" stays on record.

The table lives in the event store's database (``migrations/versions/0002``); the registry
opens its own engine on the same URL, or shares one it is given.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from collections.abc import Iterable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal, TypeAlias, cast

import sqlalchemy as sa
from sqlalchemy.engine import URL, Connection, Engine

from backend.domain.timestamps import from_ms, normalize, to_ms
from backend.store.errors import TokenNameTaken, UnknownToken
from backend.store.factory import create_engine_for, database_url_from_env
from backend.store.schema import api_tokens
from backend.store.sql import Clock, check_schema_revision, translate_errors, utc_now
from backend.store.sqlite import write_transaction

Scope: TypeAlias = Literal["ingest", "export", "metrics"]
SCOPES: tuple[Scope, ...] = ("ingest", "export", "metrics")

SECRET_PREFIX = "ftk_"
SECRET_BYTES = 32
_MAX_SECRET_CHARS = 200  # anything longer is not one of ours: refused without a query
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,63}$")


def new_secret() -> str:
    """A fresh token secret: ``ftk_`` and 32 random bytes in URL-safe base64 (43 characters)."""
    return SECRET_PREFIX + secrets.token_urlsafe(SECRET_BYTES)


def hash_secret(secret: str) -> str:
    """The SHA-256 of a secret, hex: what the table stores and the lookup compares."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def check_name(name: str) -> str:
    """``name`` if it can name a token (letters, digits, ``_.:-``, at most 64); else ValueError."""
    if not NAME_PATTERN.fullmatch(name):
        raise ValueError(
            f"a token name is 1 to 64 letters, digits, '_', '.', ':' or '-', starting with a "
            f"letter or digit: {name!r} is not"
        )
    return name


def parse_scopes(values: Iterable[str]) -> tuple[Scope, ...]:
    """The scopes named, once each, in ``SCOPES`` order; ValueError for none or an unknown one."""
    given = set(values)
    unknown = sorted(given.difference(SCOPES))
    if unknown:
        raise ValueError(f"unknown scope {unknown[0]!r}: a token grants {' or '.join(SCOPES)}")
    if not given:
        raise ValueError(f"a token needs at least one scope ({', '.join(SCOPES)})")
    return tuple(scope for scope in SCOPES if scope in given)


@dataclass(frozen=True, slots=True)
class ApiToken:
    """A token as the registry lists it: never its secret, nor the secret's hash."""

    name: str
    scopes: tuple[Scope, ...]
    created: datetime
    revoked: datetime | None = None

    @property
    def active(self) -> bool:
        return self.revoked is None

    def grants(self, scope: Scope) -> bool:
        """Whether a request made with this token may do what ``scope`` covers."""
        return self.active and scope in self.scopes


@dataclass(frozen=True, slots=True)
class IssuedToken:
    """A token just created, with its secret: the one moment the secret exists in clear."""

    token: ApiToken
    secret: str = field(repr=False)


class TokenRegistry:
    """Create, list, revoke and look up API tokens in the store's database."""

    def __init__(
        self, engine: Engine, *, clock: Clock | None = None, owns_engine: bool = False
    ) -> None:
        self._engine = engine
        self._clock: Clock = clock or utc_now
        self._owns_engine = owns_engine
        self._url = engine.url.render_as_string(hide_password=True)
        try:
            with translate_errors(self._url, "opening the token registry"), engine.connect() as c:
                check_schema_revision(c, self._url)
        except BaseException:
            if owns_engine:
                engine.dispose()
            raise

    def create(self, name: str, scopes: Iterable[str]) -> IssuedToken:
        """A new token; ``TokenNameTaken`` if the name was ever used, ValueError if malformed."""
        check_name(name)
        granted = parse_scopes(scopes)
        secret = new_secret()
        created_ms = to_ms(normalize(self._clock()))
        row = {
            "name": name,
            "secret_sha256": hash_secret(secret),
            "scopes": " ".join(granted),
            "created_ms": created_ms,
            "revoked_ms": None,
        }
        with translate_errors(self._url, "creating an API token"), self._writing() as conn:
            if conn.execute(_by_name(name)).first() is not None:
                raise TokenNameTaken(name)
            try:
                conn.execute(api_tokens.insert(), row)
            except sa.exc.IntegrityError as exc:  # created by someone else meanwhile
                raise TokenNameTaken(name) from exc
        return IssuedToken(ApiToken(name, granted, from_ms(created_ms)), secret)

    def tokens(self) -> list[ApiToken]:
        """Every token, live and revoked, by name."""
        query = sa.select(*_PUBLIC_COLUMNS).order_by(api_tokens.c.name)
        with translate_errors(self._url, "listing API tokens"), self._engine.connect() as conn:
            return [_token(row) for row in conn.execute(query)]

    def get(self, name: str) -> ApiToken:
        with translate_errors(self._url, "reading an API token"), self._engine.connect() as conn:
            row = conn.execute(_by_name(name)).first()
        if row is None:
            raise UnknownToken(name)
        return _token(row)

    def revoke(self, name: str) -> ApiToken:
        """Revoke a token from now on; revoking it again keeps the first revocation's time."""
        revoked_ms = to_ms(normalize(self._clock()))
        with translate_errors(self._url, "revoking an API token"), self._writing() as conn:
            row = conn.execute(_by_name(name)).first()
            if row is None:
                raise UnknownToken(name)
            if row.revoked_ms is not None:
                return _token(row)
            conn.execute(
                sa.update(api_tokens).where(api_tokens.c.name == name).values(revoked_ms=revoked_ms)
            )
            row = conn.execute(_by_name(name)).one()
        return _token(row)

    def lookup(self, secret: str) -> ApiToken | None:
        """The token whose secret this is, revoked or not; None for a secret nobody issued.

        Authorisation is the caller's: check ``grants(scope)``, which is False once revoked.
        """
        if not secret.startswith(SECRET_PREFIX) or len(secret) > _MAX_SECRET_CHARS:
            return None
        query = sa.select(*_PUBLIC_COLUMNS).where(api_tokens.c.secret_sha256 == hash_secret(secret))
        with translate_errors(self._url, "checking an API token"), self._engine.connect() as conn:
            row = conn.execute(query).first()
        return None if row is None else _token(row)

    @property
    def url(self) -> str:
        return self._url

    def close(self) -> None:
        if self._owns_engine:
            self._engine.dispose()

    def __enter__(self) -> TokenRegistry:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _writing(self) -> AbstractContextManager[Connection]:
        return write_transaction(self._engine)


def open_token_registry(
    url: str | URL | None = None, *, clock: Clock | None = None
) -> TokenRegistry:
    """The registry in the database at ``url`` (default: ``FORGETRACE_DATABASE_URL``).

    ``sqlite://`` (in memory) would be a database of its own: share the store's engine instead.
    """
    engine = create_engine_for(url if url is not None else database_url_from_env())
    return TokenRegistry(engine, clock=clock, owns_engine=True)


_PUBLIC_COLUMNS = (
    api_tokens.c.name,
    api_tokens.c.scopes,
    api_tokens.c.created_ms,
    api_tokens.c.revoked_ms,
)


def _by_name(name: str) -> sa.Select[str, str, int, int | None]:
    return sa.select(*_PUBLIC_COLUMNS).where(api_tokens.c.name == name)


def _token(row: sa.Row[str, str, int, int | None]) -> ApiToken:
    scopes = cast(tuple[Scope, ...], tuple(s for s in row.scopes.split() if s in SCOPES))
    revoked = None if row.revoked_ms is None else from_ms(row.revoked_ms)
    return ApiToken(row.name, scopes, from_ms(row.created_ms), revoked)
