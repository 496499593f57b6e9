"""Signing in and out: the browser session, kept server-side (``backend.store.users``).

    POST   /api/session   {"username", "password"} -> the user, role and CSRF token; sets the cookie
    GET    /api/session   who is signed in (and the CSRF token again, for a reloaded page)
    DELETE /api/session   sign out: the session ends on the server, the cookie is cleared

The cookie ``forgetrace_session`` holds the session secret: ``HttpOnly`` (no script reads it),
``SameSite=Strict`` (other sites' pages do not send it), ``Path=/``, ``Secure`` when the request
came over HTTPS, and ``Max-Age`` the absolute timeout. Every login starts a new session with a
new secret, and ends the one the browser presented, if any: a secret planted before the login
(session fixation) is worth nothing after it.

A wrong password, an unknown username and a disabled account get the same 401 and message, so
the answer does not tell which usernames exist. Repeated failures from one address for one
username are slowed down (``backend.api.login_limit``): 429 with ``Retry-After``.

Answers that carry the CSRF token are ``Cache-Control: no-store``.
"""

from __future__ import annotations

import logging
import math
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from backend.api.csrf import csrf_token
from backend.api.login_limit import LoginLimiter
from backend.api.roles import (
    COOKIE_CHALLENGE,
    SESSION_COOKIE,
    Permission,
    Principal,
    require,
)
from backend.api.schemas import Problem
from backend.domain.timestamps import UtcTime
from backend.store.users import (
    MAX_PASSWORD_CHARS,
    Role,
    Session,
    UnknownUser,
    UserRegistry,
    normalize_username,
)

log = logging.getLogger(__name__)

WRONG_CREDENTIALS = "the username or password is wrong"
"""The one message for every failed login: no answer tells which usernames exist."""


class LoginRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    username: str = Field(min_length=1, max_length=64, description="The user's name.")
    password: str = Field(
        min_length=1, max_length=MAX_PASSWORD_CHARS, description="The user's password."
    )


class SignedIn(BaseModel):
    username: str
    role: Role
    csrf_token: str = Field(
        description="Send it as the `X-CSRF-Token` header with every request that changes "
        "something; it lasts as long as the session."
    )
    expires: UtcTime = Field(description="When the session ends at the latest (absolute).")
    idle_timeout_s: float = Field(description="It ends sooner after this long without requests.")


Me = Annotated[Principal, Depends(require(Permission.OWN_SESSION))]

_SESSION_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "Not signed in, or the session has ended."},
    403: {"model": Problem, "description": "An API token, or a missing CSRF token."},
}


def sessions_router(users: UserRegistry | None, limiter: LoginLimiter) -> APIRouter:
    """The session routes over ``users``; without a registry nobody can sign in (401)."""
    router = APIRouter(prefix="/api/session", tags=["session"])

    @router.post(
        "",
        response_model=SignedIn,
        responses={
            401: {"model": Problem, "description": "Wrong username or password."},
            429: {"model": Problem, "description": "Too many failures: see `Retry-After`."},
        },
    )
    def sign_in(body: LoginRequest, request: Request, response: Response) -> SignedIn:
        """Sign in with a username and password: a new session, in the cookie."""
        # Read by hand, not as the Session scheme: signing in needs no session.
        presented = request.cookies.get(SESSION_COOKIE)
        username = normalize_username(body.username)
        address = request.client.host if request.client is not None else "unknown"
        wait_s = limiter.retry_after_s(username, address)
        if wait_s > 0:
            log.info("login for %r from %s refused: rate limited", username, address)
            raise HTTPException(
                status_code=status.HTTP_429_TOO_MANY_REQUESTS,
                detail=(
                    f"too many failed logins for this username from {address}: try again in "
                    f"{math.ceil(wait_s)} s"
                ),
                headers={"Retry-After": str(math.ceil(wait_s))},
            )
        user = None if users is None else users.authenticate(username, body.password)
        issued = None
        if user is not None and users is not None:
            limiter.succeeded(username, address)
            if presented:
                users.end_session(presented, why="login")
            try:
                issued = users.start_session(user)
            except UnknownUser:  # disabled between the password check and now
                issued = None
        if issued is None:
            limiter.failed(username, address)
            log.info("login for %r from %s refused: wrong credentials", username, address)
            raise HTTPException(
                status_code=status.HTTP_401_UNAUTHORIZED,
                detail=WRONG_CREDENTIALS,
                headers={"WWW-Authenticate": COOKIE_CHALLENGE},
            )
        response.set_cookie(
            SESSION_COOKIE,
            issued.secret,
            max_age=_max_age_s(issued.session),
            path="/",
            secure=request.url.scheme == "https",
            httponly=True,
            samesite="strict",
        )
        response.headers["Cache-Control"] = "no-store"
        log.info("%r signed in from %s", username, address)
        return _signed_in(issued.session, issued.secret, users)

    @router.get("", response_model=SignedIn, responses=_SESSION_ERRORS)
    def whoami(me: Me, response: Response) -> SignedIn:
        """Who is signed in, the session's CSRF token, and until when it lasts."""
        # OWN_SESSION is granted to no token scope, so ``me`` is always a session's principal.
        assert me.session is not None
        assert me.session_secret is not None
        response.headers["Cache-Control"] = "no-store"
        return _signed_in(me.session, me.session_secret, users)

    @router.delete(
        "",
        status_code=status.HTTP_204_NO_CONTENT,
        response_class=Response,
        responses=_SESSION_ERRORS,
    )
    def sign_out(me: Me, request: Request) -> Response:
        """Sign out: the session ends on the server at once, whatever the browser keeps."""
        assert me.session_secret is not None  # as in whoami
        assert users is not None  # a session was found, so there is a registry
        users.end_session(me.session_secret, why="logout")
        log.info("%r signed out", me.name)
        answer = Response(status_code=status.HTTP_204_NO_CONTENT)
        answer.delete_cookie(
            SESSION_COOKIE,
            path="/",
            secure=request.url.scheme == "https",
            httponly=True,
            samesite="strict",
        )
        return answer

    return router


def _max_age_s(session: Session) -> int:
    return max(0, math.floor((session.expires - session.created).total_seconds()))


def _signed_in(session: Session, secret: str, users: UserRegistry | None) -> SignedIn:
    idle_s = users.policy.idle_timeout_s if users is not None else 0.0
    return SignedIn(
        username=session.user.username,
        role=session.user.role,
        csrf_token=csrf_token(secret),
        expires=session.expires,
        idle_timeout_s=idle_s,
    )
