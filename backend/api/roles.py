"""Who may do what: permissions, the roles and token scopes that grant them, and ``require``.

Every route but the public ones (health, the OpenAPI schema, login) depends on
``require(permission)``, which authenticates the request and checks ``RULES``::

    permission    signed-in users          API token scope
    read          viewer and above         -
    own-session   viewer and above         -
    command       operator and above       -
    export        manager and above        export
    administer    admin                    -
    monitor       admin                    metrics
    ingest        -                        ingest

A request is authenticated by one of:

- an API token, ``Authorization: Bearer <secret>`` (``backend.api.auth``): for machines. It
  is tried first when present, and needs no CSRF token (a browser never adds one by itself);
- the session cookie ``forgetrace_session`` (``backend.api.sessions``): for people. A request
  that may change something (not GET, HEAD, OPTIONS) must also carry the session's
  ``X-CSRF-Token`` header (``backend.api.csrf``), checked before the role is.

Answers: 401 when the request names nobody (no credentials, an unknown or ended session, an
unknown or revoked token); 403 when it names someone who may not do this, or a cookie request
lacks its CSRF token; each says which. The role matrix test holds every route to its rule.

The registries are the app's (``app.state.users`` and ``app.state.tokens``, set by
``create_app``), so a router adds a rule with ``Depends(require(Permission.COMMAND))`` alone.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials
from fastapi.security.utils import get_authorization_scheme_param

from backend.api.auth import Credentials, token_with_scope
from backend.api.csrf import CSRF_HEADER, csrf_problem
from backend.store.tokens import ApiToken, Scope, TokenRegistry
from backend.store.users import Role, Session, UserRegistry, role_rank

SESSION_COOKIE = "forgetrace_session"
COOKIE_CHALLENGE = f'Cookie realm="forgetrace", cookie-name="{SESSION_COOKIE}"'
"""The ``WWW-Authenticate`` of a 401 that only signing in can answer."""


class Permission(StrEnum):
    READ = "read"
    """The live state, the state at a past instant, the event log, histories."""
    OWN_SESSION = "own-session"
    """See and end one's own session."""
    COMMAND = "command"
    """Register or dispatch a workpiece, mark a crane failed, recover one."""
    EXPORT = "export"
    """Download exports and analytics reports."""
    ADMINISTER = "administer"
    """Manage users, see and change camera sources and their credentials."""
    MONITOR = "monitor"
    """Scrape the Prometheus metrics (``GET /metrics``): a scraper's token, or an admin."""
    INGEST = "ingest"
    """Post recorded facts and telemetry: perception workers only."""


@dataclass(frozen=True, slots=True)
class Rule:
    """Who holds a permission: users of ``least_role`` or above, tokens with ``scope``."""

    doing: str
    """What the permission lets one do, for messages: "read the state and the log"."""
    least_role: Role | None
    """None: no signed-in user may, whatever their role."""
    scope: Scope | None = None
    """None: no API token may."""


RULES: Mapping[Permission, Rule] = MappingProxyType(
    {
        Permission.READ: Rule("read the state and the event log", "viewer"),
        Permission.OWN_SESSION: Rule("use a session", "viewer"),
        Permission.COMMAND: Rule("send commands", "operator"),
        Permission.EXPORT: Rule("download exports and analytics", "manager", "export"),
        Permission.ADMINISTER: Rule("administer users and cameras", "admin"),
        Permission.MONITOR: Rule("read the metrics", "admin", "metrics"),
        Permission.INGEST: Rule("ingest facts and telemetry", None, "ingest"),
    }
)


@dataclass(frozen=True, slots=True)
class Principal:
    """Who a request is from: a signed-in user (``session``) or a machine (``token``)."""

    name: str
    role: Role | None = None
    session: Session | None = None
    token: ApiToken | None = None
    session_secret: str | None = field(default=None, repr=False)
    """The cookie's value, for a session: ``backend.api.sessions`` derives the CSRF token."""


_session_cookie = APIKeyCookie(
    name=SESSION_COOKIE,
    auto_error=False,
    scheme_name="Session",
    description=(
        "The browser session that `POST /api/session` starts. A request that changes "
        f"something must also send the session's CSRF token as the `{CSRF_HEADER}` header."
    ),
)
SessionSecret = Annotated[str | None, Depends(_session_cookie)]
"""The session cookie's value, declared in the OpenAPI schema as the ``Session`` scheme."""


def users_of(request: Request) -> UserRegistry | None:
    registry: UserRegistry | None = getattr(request.app.state, "users", None)
    return registry


def tokens_of(request: Request) -> TokenRegistry | None:
    registry: TokenRegistry | None = getattr(request.app.state, "tokens", None)
    return registry


def require(permission: Permission) -> Callable[..., Principal]:
    """A dependency returning the request's principal once it may do ``permission``.

    The OpenAPI schema lists, for each route, only the schemes its rule accepts (a session, a
    token, or either); credentials of the other kind are still read, to answer 403 not 401.
    """
    rule = RULES[permission]

    def check(
        request: Request, credentials: HTTPAuthorizationCredentials | None, secret: str | None
    ) -> Principal:
        if credentials is not None:
            return _by_token(rule, tokens_of(request), credentials)
        if secret:
            return _by_session(rule, request, secret)
        raise _nobody(rule)

    if rule.scope is not None and rule.least_role is not None:

        def session_or_token(
            request: Request, credentials: Credentials, secret: SessionSecret
        ) -> Principal:
            return check(request, credentials, secret)

        return session_or_token
    if rule.scope is not None:

        def token_only(request: Request, credentials: Credentials) -> Principal:
            return check(request, credentials, request.cookies.get(SESSION_COOKIE))

        return token_only

    def session_only(request: Request, secret: SessionSecret) -> Principal:
        return check(request, _bearer_of(request), secret)

    return session_only


def _bearer_of(request: Request) -> HTTPAuthorizationCredentials | None:
    """The request's bearer credentials, read without declaring the scheme for the route."""
    scheme, credentials = get_authorization_scheme_param(request.headers.get("Authorization"))
    if scheme.lower() != "bearer" or not credentials:
        return None
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=credentials)


def _by_token(
    rule: Rule, tokens: TokenRegistry | None, credentials: HTTPAuthorizationCredentials
) -> Principal:
    if rule.scope is not None:
        granted = token_with_scope(tokens, rule.scope)(credentials)
        return Principal(granted.name, token=granted)
    # No scope grants this: a live token is still told apart from a bad one (401, not 403).
    token = None if tokens is None else tokens.lookup(credentials.credentials)
    if token is None or not token.active:
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="the API token is not valid",
            headers={"WWW-Authenticate": 'Bearer realm="forgetrace", error="invalid_token"'},
        )
    least = rule.least_role or "admin"
    raise HTTPException(
        status_code=status.HTTP_403_FORBIDDEN,
        detail=(
            f"an API token cannot {rule.doing} ({token.name!r} presented): sign in as a "
            f"{least} or above"
        ),
    )


def _by_session(rule: Rule, request: Request, secret: str) -> Principal:
    users = users_of(request)
    session = None if users is None else users.session(secret)
    if session is None:
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="the session has ended or expired: sign in again (POST /api/session)",
            headers={"WWW-Authenticate": COOKIE_CHALLENGE},
        )
    problem = csrf_problem(request.method, request.headers.get(CSRF_HEADER), secret)
    if problem is not None:
        raise HTTPException(status_code=status.HTTP_403_FORBIDDEN, detail=problem)
    user = session.user
    if rule.least_role is None:
        raise HTTPException(
            status_code=status.HTTP_403_FORBIDDEN,
            detail=(
                f"only an API token with the {rule.scope!r} scope may {rule.doing}, "
                "not a signed-in user"
            ),
        )
    if role_rank(user.role) < role_rank(rule.least_role):
        raise HTTPException(
            status_code=status.HTTP_403_FORBIDDEN,
            detail=(
                f"{user.username!r} is a {user.role}: to {rule.doing} takes the "
                f"{rule.least_role} role or above"
            ),
        )
    return Principal(user.username, role=user.role, session=session, session_secret=secret)


def _nobody(rule: Rule) -> HTTPException:
    if rule.least_role is None:
        how = "send an API token as `Authorization: Bearer <secret>`"
        challenge = 'Bearer realm="forgetrace"'
    elif rule.scope is None:
        how = "sign in first (POST /api/session)"
        challenge = COOKIE_CHALLENGE
    else:
        how = "sign in first (POST /api/session) or send an API token"
        challenge = f'{COOKIE_CHALLENGE}, Bearer realm="forgetrace"'
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=f"to {rule.doing}, {how}",
        headers={"WWW-Authenticate": challenge},
    )
