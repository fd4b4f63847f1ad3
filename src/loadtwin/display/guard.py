"""Access rules for the viser display, which has none of its own (viser 1.1).

viser serves its page and its websocket from one ``websockets.asyncio.server.serve`` call with
a ``process_request`` hook (``viser/infra/_infra.py``). :func:`install` wraps that ``serve``
once per process; for the servers registered with :func:`register` (by requested host and
port) the wrapper puts :class:`Guard` in front of viser's own ``process_request``:

* **Same origin**: a websocket upgrade whose ``Origin`` header is not ``http://`` + the request's
  own ``Host`` header is refused (403). A page from another site can thus not drive or read the
  display through the operator's browser.
* **Token** (optional): every request must carry the token, as ``?token=...`` in the URL (the
  page then sets a cookie, ``HttpOnly``, ``SameSite=Strict``) or as that cookie; otherwise 401.

:func:`disable_share_url` replaces the server's ``request_share_url`` (the handler of the
client's "share" request, which opens a public tunnel) with a refusal.
``tests/test_display_guard.py`` fails when a viser update changes what this relies on.
"""

from __future__ import annotations

import hmac
import http
import logging
import threading
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs, urlsplit

import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

__all__ = ["COOKIE", "Guard", "disable_share_url", "install", "register", "unregister"]

log = logging.getLogger(__name__)

COOKIE = "loadtwin_token"

_lock = threading.Lock()
_guards: dict[tuple[str, int], Guard] = {}
_installed = False


def _refuse(status: http.HTTPStatus, text: str) -> Response:
    body = f"{text}\n".encode()
    headers = Headers({"Content-Type": "text/plain", "Content-Length": str(len(body))})
    return Response(status.value, status.phrase, headers, body)


class Guard:
    """The access check of one display server (module docstring).

    Args:
        token: Access token, or None for none.

    Attributes:
        refused_origin, refused_token: Requests refused, by reason.
    """

    def __init__(self, token: str | None = None) -> None:
        self.token = token
        self.refused_origin = 0
        self.refused_token = 0

    def _token_ok(self, request: Request) -> tuple[bool, bool]:
        """(allowed, from the URL)."""
        if self.token is None:
            return True, False
        q = parse_qs(urlsplit(request.path).query).get("token", [])
        if q and hmac.compare_digest(q[0], self.token):
            return True, True
        for part in request.headers.get("Cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE and hmac.compare_digest(value, self.token):
                return True, False
        return False, False

    def check(self, request: Request) -> Response | None:
        """None when the request may go on to viser, else the refusal."""
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origin = request.headers.get("Origin")
            host = request.headers.get("Host", "")
            if origin is None or origin.rstrip("/") not in (f"http://{host}", f"https://{host}"):
                self.refused_origin += 1
                return _refuse(http.HTTPStatus.FORBIDDEN, "cross-origin websocket refused")
        ok, _ = self._token_ok(request)
        if not ok:
            self.refused_token += 1
            return _refuse(http.HTTPStatus.UNAUTHORIZED, "access token required: URL?token=...")
        return None

    def wrap(self, inner: Callable[..., Any] | None) -> Callable[..., Any]:
        """A ``process_request`` that checks first, then calls viser's ``inner``."""

        def process_request(connection: Any, request: Request) -> Response | None:
            refused = self.check(request)
            if refused is not None:
                return refused
            resp = inner(connection, request) if inner is not None else None
            if resp is not None and self.token is not None and self._token_ok(request)[1]:
                resp.headers["Set-Cookie"] = (
                    f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"
                )
            return resp

        return process_request


def install() -> None:
    """Wrap ``websockets.asyncio.server.serve`` (once) so registered servers are guarded."""
    global _installed
    with _lock:
        if _installed:
            return
        original = websockets.asyncio.server.serve

        def serve(handler: Any, host: Any = None, port: Any = None, **kw: Any) -> Any:
            with _lock:
                h, p = str(host), int(port or 0)
                guard = _guards.get((h, p))
                if guard is None:  # viser retrying the next port: still guarded
                    near = [q for (gh, q) in _guards if gh == h and 0 < q <= p < q + 1000]
                    guard = _guards[(h, max(near))] if near else None
            if guard is not None:
                kw["process_request"] = guard.wrap(kw.get("process_request"))
            return original(handler, host, port, **kw)

        serve.__wrapped__ = original  # type: ignore[attr-defined]
        websockets.asyncio.server.serve = serve  # type: ignore[assignment,misc]
        _installed = True


def register(host: str, port: int, guard: Guard) -> None:
    """Guard the server that viser will start on ``host:port`` (as requested)."""
    install()
    with _lock:
        _guards[(host, port)] = guard


def unregister(host: str, port: int) -> None:
    with _lock:
        _guards.pop((host, port), None)


def disable_share_url(server: Any) -> None:
    """Make the viser server refuse share-URL requests (no public tunnel)."""

    def refuse(*args: Any, **kwargs: Any) -> None:
        log.warning("share URL requested by a client: refused (disabled by loadtwin)")
        return None

    server.request_share_url = refuse
