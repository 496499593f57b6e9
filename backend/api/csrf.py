"""CSRF protection for requests that a browser authenticates with the session cookie.

A browser attaches the session cookie to any request for our origin, including one that a page
on another site makes it send; ``SameSite=Strict`` stops most of those, but not all (a sibling
subdomain is "same site", an old browser ignores the attribute). So every state-changing
request made with the cookie must also carry the header ``X-CSRF-Token`` with the session's
token, which another site's page can neither read nor guess: a cross-origin form or ``fetch``
cannot set the header without a CORS preflight, which the API never grants.

The token is an HMAC-SHA256 of a fixed label keyed by the session secret (OWASP's "signed
double-submit cookie" pattern, tied to the session): the server derives it again from the
cookie on every request, so nothing more is stored, it changes with every login, and knowing
the token reveals nothing about the HttpOnly cookie it was derived from. Requests made with an
API token (``Authorization: Bearer``) are exempt: a browser never attaches those by itself.
"""

from __future__ import annotations

import base64
import hashlib
import hmac

CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing (RFC 9110 section 9.2.1): they need no CSRF token."""

_LABEL = b"forgetrace csrf token v1"


def csrf_token(session_secret: str) -> str:
    """The CSRF token of the session whose cookie carries ``session_secret``."""
    digest = hmac.new(session_secret.encode("utf-8"), _LABEL, hashlib.sha256).digest()
    return base64.urlsafe_b64encode(digest).rstrip(b"=").decode("ascii")


def csrf_problem(method: str, presented: str | None, session_secret: str) -> str | None:
    """Why a cookie-authenticated request must be refused, or None if it may go on."""
    if method.upper() in SAFE_METHODS:
        return None
    if not presented:
        return (
            f"a {method.upper()} request signed in by cookie must carry the {CSRF_HEADER} header "
            "with the csrf_token that POST or GET /api/session returned: it is missing"
        )
    if not hmac.compare_digest(presented.encode("utf-8"), csrf_token(session_secret).encode()):
        return (
            f"the {CSRF_HEADER} header does not match this session's token: fetch it again "
            "with GET /api/session"
        )
    return None
