"""Bearer-token authentication for machine clients (RFC 6750), checked against ``TokenRegistry``.

``token_with_scope(tokens, scope)`` is a FastAPI dependency: the request's
``Authorization: Bearer <secret>`` must name a live token that grants ``scope``.

- no bearer credentials, an unknown secret, a revoked token: 401 with ``WWW-Authenticate``;
- a live token without the scope: 403 (``error="insufficient_scope"``).

The secret is never logged, echoed in an answer or kept: only the token's name leaves here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from backend.domain.timestamps import format_time
from backend.store.tokens import ApiToken, Scope, TokenRegistry

_bearer = HTTPBearer(
    auto_error=False,
    scheme_name="ApiToken",
    description="A worker's API token, from `forgetrace users token create --scope ingest`.",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def _unauthorised(message: str, error: str | None = None) -> HTTPException:
    challenge = 'Bearer realm="forgetrace"'
    if error is not None:
        challenge += f', error="{error}"'
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=message,
        headers={"WWW-Authenticate": challenge},
    )


def token_with_scope(
    tokens: TokenRegistry | None, scope: Scope
) -> Callable[[HTTPAuthorizationCredentials | None], ApiToken]:
    """A dependency returning the request's token, once it is known, live and grants ``scope``.

    Without a registry (``tokens`` None) no token exists, so every request is refused with 401.
    """

    def authorised(credentials: Credentials) -> ApiToken:
        if credentials is None:
            raise _unauthorised("send an API token as `Authorization: Bearer <secret>`")
        token = None if tokens is None else tokens.lookup(credentials.credentials)
        if token is None:
            raise _unauthorised("the API token is not valid", "invalid_token")
        if token.revoked is not None:
            raise _unauthorised(
                f"the API token {token.name!r} was revoked at {format_time(token.revoked)}",
                "invalid_token",
            )
        if not token.grants(scope):
            granted = ", ".join(token.scopes)
            raise HTTPException(
                status_code=status.HTTP_403_FORBIDDEN,
                detail=f"the API token {token.name!r} grants {granted}, not {scope!r}",
                headers={
                    "WWW-Authenticate": (
                        f'Bearer realm="forgetrace", error="insufficient_scope", scope="{scope}"'
                    )
                },
            )
        return token

    return authorised
