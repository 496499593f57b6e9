"""Users who sign in with a password, and their server-side browser sessions.

A user is a username, one role and a password. Roles, least to most trusted::

    viewer     a supervisor: reads the live state, the history and the event log
    operator   also commands: registers and dispatches workpieces, fails and recovers cranes
    manager    also downloads exports and analytics
    admin      also manages users and camera credentials

(what each role may do is ``backend.api.roles``; this module only keeps who holds which).

Passwords are hashed with argon2id through pwdlib (``PasswordHash.recommended()``: RFC 9106's
second recommended option, 64 MiB, 3 passes, 4 lanes); only the hash is stored. A hash made
with weaker parameters than the registry's is replaced at the next successful login. Signing in
as an unknown user costs the same hash verification as a wrong password, so the time an answer
takes does not tell an attacker which usernames exist.

A session is 32 random bytes (the cookie's value, the "session secret"); the table keeps only
its SHA-256, like ``backend.store.tokens`` does for API tokens, so a copy of the database cannot
be replayed as a cookie. A session is good until the first of:

- ``SessionPolicy.idle_timeout_s`` without a request (inactivity; OWASP's session management
  cheat sheet suggests 15 to 30 minutes for this kind of application),
- ``SessionPolicy.absolute_timeout_s`` after the login, however busy (one shift and a half),
- its end: a logout, a new login from the same browser (the old session is ended so that a
  secret fixed before the login is worth nothing after it), or the user being disabled, which
  ends every session of theirs in the same transaction.

"Last seen" is written at most once per ``SessionPolicy.touch_interval_s``, not at every
request, so reading the state does not become a database write; the inactivity timeout is
therefore exact to within that interval, and never longer than configured.

Time comes from the registry's ``clock`` (tests step it, they do not sleep). The tables live in
the event store's database (``migrations/versions/0003``).
"""

from __future__ import annotations

import hashlib
import re
import secrets
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from datetime import datetime
from functools import cached_property
from typing import Literal, TypeAlias, cast

import sqlalchemy as sa
from pwdlib import PasswordHash
from sqlalchemy.engine import URL, Connection, Engine

from backend.domain.timestamps import from_ms, normalize, to_ms
from backend.store.errors import StoreError
from backend.store.factory import create_engine_for, database_url_from_env
from backend.store.schema import ROLE_NAMES, user_sessions, users
from backend.store.sql import Clock, check_schema_revision, translate_errors, utc_now
from backend.store.sqlite import write_transaction

Role: TypeAlias = Literal["viewer", "operator", "manager", "admin"]
ROLES: tuple[Role, ...] = ("viewer", "operator", "manager", "admin")
"""Least to most trusted: a role may do everything the roles before it may."""
assert ROLES == ROLE_NAMES, "the roles here and the table's CHECK constraint must agree"

USERNAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.\-]{0,63}$")
MIN_PASSWORD_CHARS = 12
MAX_PASSWORD_CHARS = 1024
"""argon2 takes any length; the cap makes a megabyte "password" a cheap refusal, not work."""
SESSION_SECRET_BYTES = 32
_MAX_SECRET_CHARS = 200  # a cookie longer than this is not one of ours: refused without a query
GENERATED_PASSWORD_BYTES = 18  # 144 bits, 24 URL-safe characters: typed once, then saved

EndReason: TypeAlias = Literal["logout", "login", "disabled"]


class UserNameTaken(StoreError):
    """A user of this name exists already, active or disabled: names are never reused."""

    def __init__(self, username: str) -> None:
        super().__init__(
            f"a user named {username!r} exists already (names are never reused, even after "
            "the account is disabled): choose another name"
        )
        self.username = username

    def __reduce__(self) -> tuple[type[UserNameTaken], tuple[str]]:
        return (type(self), (self.username,))


class UnknownUser(StoreError):
    """No user has this name."""

    def __init__(self, username: str) -> None:
        super().__init__(f"no user is named {username!r} (`forgetrace users list`)")
        self.username = username

    def __reduce__(self) -> tuple[type[UnknownUser], tuple[str]]:
        return (type(self), (self.username,))


def normalize_username(username: str) -> str:
    """Usernames are compared without case: ``Anna`` signs in as ``anna``."""
    return username.lower()


def check_username(username: str) -> str:
    """The normalized ``username`` if it can name a user; else ValueError saying why not."""
    name = normalize_username(username)
    if not USERNAME_PATTERN.fullmatch(name):
        raise ValueError(
            "a username is 1 to 64 letters, digits, '_', '.' or '-', starting with a letter or "
            f"digit: {username!r} is not"
        )
    return name


def check_password(password: str) -> str:
    """``password`` if it is long enough to stand a guessing attack; else ValueError."""
    if len(password) < MIN_PASSWORD_CHARS:
        raise ValueError(
            f"a password needs at least {MIN_PASSWORD_CHARS} characters, this one has "
            f"{len(password)} (leave it out and one is generated)"
        )
    if len(password) > MAX_PASSWORD_CHARS:
        raise ValueError(f"a password has at most {MAX_PASSWORD_CHARS} characters")
    return password


def check_role(role: str) -> Role:
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: a user is one of {', '.join(ROLES)}")
    return role


def new_password() -> str:
    """A strong password for a new account (144 random bits, URL-safe base64)."""
    return secrets.token_urlsafe(GENERATED_PASSWORD_BYTES)


def new_session_secret() -> str:
    return secrets.token_urlsafe(SESSION_SECRET_BYTES)


def hash_session_secret(secret: str) -> str:
    """The SHA-256 of a session secret, hex: what the table stores and a lookup compares.

    The secret has 256 random bits, so a fast hash is enough (no password hash needed), and the
    lookup by hash needs no constant-time comparison.
    """
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def role_rank(role: Role) -> int:
    return ROLES.index(role)


@dataclass(frozen=True, slots=True)
class SessionPolicy:
    """How long a session lasts. Defaults: 30 minutes idle, 12 hours at most."""

    idle_timeout_s: float = 30 * 60
    absolute_timeout_s: float = 12 * 60 * 60
    touch_every_s: float | None = None
    """How stale "last seen" may get before a request writes it again; None: a tenth of the
    inactivity timeout, at most a minute."""

    def __post_init__(self) -> None:
        if not 0 < self.idle_timeout_s <= self.absolute_timeout_s:
            raise ValueError(
                "need 0 < idle_timeout_s <= absolute_timeout_s, got "
                f"{self.idle_timeout_s} and {self.absolute_timeout_s}"
            )
        if self.touch_every_s is not None and not 0 <= self.touch_every_s < self.idle_timeout_s:
            raise ValueError(
                f"touch_every_s must be at least 0 and below idle_timeout_s "
                f"({self.idle_timeout_s}), got {self.touch_every_s}"
            )

    @property
    def touch_interval_s(self) -> float:
        if self.touch_every_s is not None:
            return self.touch_every_s
        return min(60.0, self.idle_timeout_s / 10)


@dataclass(frozen=True, slots=True)
class User:
    """A user as the registry lists them: never their password, nor its hash."""

    username: str
    role: Role
    created: datetime
    disabled: datetime | None = None

    @property
    def active(self) -> bool:
        return self.disabled is None


@dataclass(frozen=True, slots=True)
class Session:
    """A live session: whose it is, and until when it lasts (whichever comes first)."""

    user: User
    created: datetime
    last_seen: datetime
    expires: datetime
    """The absolute end: the login plus ``absolute_timeout_s``."""
    idle_until: datetime
    """When it ends unless another request comes first."""


@dataclass(frozen=True, slots=True)
class IssuedSession:
    """A session just started, with its secret: the cookie's value, never stored."""

    session: Session
    secret: str = field(repr=False)


@dataclass(frozen=True, slots=True)
class Disabled:
    """What ``disable`` did: the user as now stored, and how many live sessions it ended."""

    user: User
    sessions_ended: int
    already: bool


class UserRegistry:
    """Add, list, disable and authenticate users; start, check and end their sessions."""

    def __init__(
        self,
        engine: Engine,
        *,
        clock: Clock | None = None,
        policy: SessionPolicy | None = None,
        hasher: PasswordHash | None = None,
        owns_engine: bool = False,
    ) -> None:
        self._engine = engine
        self._clock: Clock = clock or utc_now
        self._policy = policy or SessionPolicy()
        self._hasher = hasher or PasswordHash.recommended()
        self._owns_engine = owns_engine
        self._url = engine.url.render_as_string(hide_password=True)
        try:
            with translate_errors(self._url, "opening the user registry"), engine.connect() as c:
                check_schema_revision(c, self._url)
        except BaseException:
            if owns_engine:
                engine.dispose()
            raise

    # -- accounts -------------------------------------------------------------------------

    def add(self, username: str, role: str, password: str) -> User:
        """A new user; ``UserNameTaken`` if the name was ever used, ValueError if malformed."""
        name = check_username(username)
        granted = check_role(role)
        check_password(password)
        # Hash before the transaction: argon2 takes tens of milliseconds, the lock should not.
        password_hash = self._hasher.hash(password)
        created_ms = self._now_ms()
        row = {
            "username": name,
            "role": granted,
            "password_hash": password_hash,
            "created_ms": created_ms,
            "disabled_ms": None,
        }
        with translate_errors(self._url, "adding a user"), self._writing() as conn:
            if conn.execute(_user_by_name(name)).first() is not None:
                raise UserNameTaken(name)
            try:
                conn.execute(users.insert(), row)
            except sa.exc.IntegrityError as exc:  # added by someone else meanwhile
                raise UserNameTaken(name) from exc
        return User(name, granted, from_ms(created_ms))

    def users(self) -> list[User]:
        """Every user, active and disabled, by name."""
        query = sa.select(*_USER_COLUMNS).order_by(users.c.username)
        with translate_errors(self._url, "listing users"), self._engine.connect() as conn:
            return [_user(row) for row in conn.execute(query)]

    def get(self, username: str) -> User:
        name = normalize_username(username)
        with translate_errors(self._url, "reading a user"), self._engine.connect() as conn:
            row = conn.execute(_user_by_name(name)).first()
        if row is None:
            raise UnknownUser(name)
        return _user(row)

    def disable(self, username: str) -> Disabled:
        """Disable a user from now on and end every session of theirs, in one transaction."""
        name = normalize_username(username)
        now_ms = self._now_ms()
        with translate_errors(self._url, "disabling a user"), self._writing() as conn:
            # FOR UPDATE: a login running beside this waits, then sees the user disabled.
            row = conn.execute(_user_by_name(name).with_for_update()).first()
            if row is None:
                raise UnknownUser(name)
            already = row.disabled_ms is not None
            if not already:
                conn.execute(
                    sa.update(users).where(users.c.username == name).values(disabled_ms=now_ms)
                )
            ended = conn.execute(
                sa.update(user_sessions)
                .where(user_sessions.c.username == name, user_sessions.c.ended_ms.is_(None))
                .values(ended_ms=now_ms, ended_why="disabled")
            ).rowcount
            row = conn.execute(_user_by_name(name)).one()
        return Disabled(_user(row), int(ended), already)

    def authenticate(self, username: str, password: str) -> User | None:
        """The user, if ``password`` is theirs and the account is active; None otherwise.

        None says nothing more: an unknown name, a wrong password and a disabled account look
        alike to the caller, and take the same argon2 verification to find out.
        """
        name = normalize_username(username)
        if len(password) > MAX_PASSWORD_CHARS or not USERNAME_PATTERN.fullmatch(name):
            return None
        with translate_errors(self._url, "checking a password"), self._engine.connect() as conn:
            row = conn.execute(
                sa.select(*_USER_COLUMNS, users.c.password_hash).where(users.c.username == name)
            ).first()
        if row is None:
            self._hasher.verify(password, self._decoy_hash)
            return None
        valid, rehashed = self._hasher.verify_and_update(password, row.password_hash)
        if not valid or row.disabled_ms is not None:
            return None
        if rehashed is not None:
            with translate_errors(self._url, "rehashing a password"), self._writing() as conn:
                conn.execute(
                    sa.update(users)
                    .where(users.c.username == name, users.c.password_hash == row.password_hash)
                    .values(password_hash=rehashed)
                )
        return User(row.username, cast(Role, row.role), from_ms(row.created_ms))

    # -- sessions -------------------------------------------------------------------------

    def start_session(self, user: User) -> IssuedSession:
        """A new session for ``user``; ``UnknownUser`` if they are gone or disabled meanwhile."""
        secret = new_session_secret()
        now_ms = self._now_ms()
        expires_ms = now_ms + round(self._policy.absolute_timeout_s * 1000)
        with translate_errors(self._url, "starting a session"), self._writing() as conn:
            row = conn.execute(_user_by_name(user.username).with_for_update()).first()
            if row is None or row.disabled_ms is not None:
                raise UnknownUser(user.username)
            conn.execute(
                user_sessions.insert(),
                {
                    "session_sha256": hash_session_secret(secret),
                    "username": user.username,
                    "created_ms": now_ms,
                    "last_seen_ms": now_ms,
                    "expires_ms": expires_ms,
                    "ended_ms": None,
                    "ended_why": None,
                },
            )
        session = self._session(_user(row), now_ms, now_ms, expires_ms)
        return IssuedSession(session, secret)

    def session(self, secret: str) -> Session | None:
        """The live session whose secret this is; None if unknown, ended, expired or disabled.

        A hit counts as activity: it moves "last seen" (at most once per ``touch_interval_s``).
        """
        if not secret or len(secret) > _MAX_SECRET_CHARS:
            return None
        digest = hash_session_secret(secret)
        query = (
            sa.select(
                *_USER_COLUMNS,
                user_sessions.c.created_ms.label("session_created_ms"),
                user_sessions.c.last_seen_ms,
                user_sessions.c.expires_ms,
                user_sessions.c.ended_ms,
            )
            .join_from(user_sessions, users, user_sessions.c.username == users.c.username)
            .where(user_sessions.c.session_sha256 == digest)
        )
        now_ms = self._now_ms()
        with translate_errors(self._url, "checking a session"), self._engine.connect() as conn:
            row = conn.execute(query).first()
        if row is None or row.ended_ms is not None or row.disabled_ms is not None:
            return None
        idle_ms = round(self._policy.idle_timeout_s * 1000)
        if now_ms >= row.expires_ms or now_ms >= row.last_seen_ms + idle_ms:
            return None
        last_seen_ms = row.last_seen_ms
        if now_ms - last_seen_ms >= self._policy.touch_interval_s * 1000:
            last_seen_ms = now_ms
            with translate_errors(self._url, "touching a session"), self._writing() as conn:
                conn.execute(
                    sa.update(user_sessions)
                    .where(
                        user_sessions.c.session_sha256 == digest,
                        user_sessions.c.last_seen_ms < now_ms,
                    )
                    .values(last_seen_ms=now_ms)
                )
        user = User(row.username, cast(Role, row.role), from_ms(row.created_ms))
        return self._session(user, row.session_created_ms, last_seen_ms, row.expires_ms)

    def end_session(self, secret: str, why: EndReason = "logout") -> bool:
        """End the session whose secret this is; False if there was no live one to end."""
        if not secret or len(secret) > _MAX_SECRET_CHARS:
            return False
        with translate_errors(self._url, "ending a session"), self._writing() as conn:
            ended = conn.execute(
                sa.update(user_sessions)
                .where(
                    user_sessions.c.session_sha256 == hash_session_secret(secret),
                    user_sessions.c.ended_ms.is_(None),
                )
                .values(ended_ms=self._now_ms(), ended_why=why)
            ).rowcount
        return bool(ended)

    # -- lifetime -------------------------------------------------------------------------

    @property
    def policy(self) -> SessionPolicy:
        return self._policy

    @property
    def url(self) -> str:
        return self._url

    def close(self) -> None:
        if self._owns_engine:
            self._engine.dispose()

    def __enter__(self) -> UserRegistry:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @cached_property
    def _decoy_hash(self) -> str:
        """A hash no password matches, verified for unknown users to take a real one's time."""
        return self._hasher.hash(secrets.token_urlsafe(32))

    def _now_ms(self) -> int:
        return to_ms(normalize(self._clock()))

    def _session(self, user: User, created_ms: int, last_seen_ms: int, expires_ms: int) -> Session:
        idle_until_ms = min(expires_ms, last_seen_ms + round(self._policy.idle_timeout_s * 1000))
        return Session(
            user=user,
            created=from_ms(created_ms),
            last_seen=from_ms(last_seen_ms),
            expires=from_ms(expires_ms),
            idle_until=from_ms(idle_until_ms),
        )

    def _writing(self) -> AbstractContextManager[Connection]:
        return write_transaction(self._engine)


def open_user_registry(
    url: str | URL | None = None,
    *,
    clock: Clock | None = None,
    policy: SessionPolicy | None = None,
    hasher: PasswordHash | None = None,
) -> UserRegistry:
    """The registry in the database at ``url`` (default: ``FORGETRACE_DATABASE_URL``).

    ``sqlite://`` (in memory) would be a database of its own: share the store's engine instead.
    """
    engine = create_engine_for(url if url is not None else database_url_from_env())
    return UserRegistry(engine, clock=clock, policy=policy, hasher=hasher, owns_engine=True)


_USER_COLUMNS = (users.c.username, users.c.role, users.c.created_ms, users.c.disabled_ms)


def _user_by_name(name: str) -> sa.Select[str, str, int, int | None]:
    return sa.select(*_USER_COLUMNS).where(users.c.username == name)


def _user(row: sa.Row[str, str, int, int | None]) -> User:
    disabled = None if row.disabled_ms is None else from_ms(row.disabled_ms)
    return User(row.username, cast(Role, row.role), from_ms(row.created_ms), disabled)
