"""Security headers on every response, errors included (an ASGI middleware).

- ``Content-Security-Policy``: scripts, styles and connections from our own origin only; no
  plugins (``object-src``), no ``<base>`` rewriting, forms post only to us, and no framing by
  anyone (``frame-ancestors``, the standard form of clickjacking protection);
- ``X-Frame-Options: DENY``: the same for browsers that predate ``frame-ancestors``;
- ``X-Content-Type-Options: nosniff``: a JSON answer is never run as a script;
- ``Referrer-Policy: no-referrer``: URLs with workpiece and time parameters stay in the shop;
- ``Cross-Origin-Opener-Policy: same-origin``: no other site's window keeps a handle on ours;
- ``Strict-Transport-Security`` when the request came over HTTPS, so the browser keeps to it.

A route that sets one of these itself keeps its own value. Written as plain ASGI, not
``BaseHTTPMiddleware``, so a streamed answer (the live stream) passes through unbuffered.
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; frame-ancestors 'none'; object-src 'none'; base-uri 'none'; "
    "form-action 'self'"
)
SECURITY_HEADERS: tuple[tuple[str, str], ...] = (
    ("Content-Security-Policy", CONTENT_SECURITY_POLICY),
    ("X-Frame-Options", "DENY"),
    ("X-Content-Type-Options", "nosniff"),
    ("Referrer-Policy", "no-referrer"),
    ("Cross-Origin-Opener-Policy", "same-origin"),
)
STRICT_TRANSPORT_SECURITY = "max-age=31536000"


class SecurityHeaders:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        over_tls = scope.get("scheme") == "https"

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS:
                    headers.setdefault(name, value)
                if over_tls:
                    headers.setdefault("Strict-Transport-Security", STRICT_TRANSPORT_SECURITY)
            await send(message)

        await self.app(scope, receive, send_with_headers)
