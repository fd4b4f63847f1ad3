"""The display's access rules (``loadtwin.display.guard``) on a live viser server on 127.0.0.1.

These fail when a viser update changes what the guard relies on: the websocket server started
through ``websockets.asyncio.server.serve`` with a ``process_request`` hook, and the share-URL
request dispatched through the server's ``request_share_url`` attribute.
"""

from __future__ import annotations

import inspect
import socket
import urllib.error
import urllib.request
from collections.abc import Iterator

import pytest
import viser
import viser.infra._infra as infra
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from loadtwin.display import OperatorDisplay

SUBPROTOCOL = f"viser-v{viser.__version__}"


def test_viser_still_starts_through_the_hook_we_wrap() -> None:
    src = inspect.getsource(infra)
    assert "websockets.asyncio.server.serve(" in src and "process_request=" in src
    vsrc = inspect.getsource(viser._viser)
    assert "self.request_share_url" in vsrc and "ShareUrlRequest" in vsrc


@pytest.fixture
def display(free_tcp_port: int) -> Iterator[OperatorDisplay]:
    d = OperatorDisplay("127.0.0.1", free_tcp_port)
    try:
        yield d
    finally:
        d.close()


def _ws(port: int, origin: str | None, path: str = "/") -> None:
    kw = {} if origin is None else {"origin": origin}
    with connect(f"ws://127.0.0.1:{port}{path}", subprotocols=[SUBPROTOCOL], **kw, open_timeout=5):  # type: ignore[arg-type]
        pass


def test_cross_origin_websocket_refused(display: OperatorDisplay) -> None:
    port = display.port
    with pytest.raises(InvalidStatus) as ei:
        _ws(port, "http://evil.example")
    assert ei.value.response.status_code == 403
    _ws(port, f"http://127.0.0.1:{port}")  # same origin: accepted
    assert display.guard.refused_origin == 1


def test_share_url_request_refused(display: OperatorDisplay) -> None:
    assert display.server.request_share_url() is None


def test_token_required(free_tcp_port: int) -> None:
    d = OperatorDisplay("127.0.0.1", free_tcp_port, token="s3cret-token-0123")
    try:
        base = f"http://127.0.0.1:{d.port}/"
        with pytest.raises(urllib.error.HTTPError) as ei:
            urllib.request.urlopen(base, timeout=5)
        assert ei.value.code == 401
        with urllib.request.urlopen(base + "?token=s3cret-token-0123", timeout=5) as r:
            assert r.status == 200
            cookie = r.headers["Set-Cookie"]
        assert cookie.startswith("loadtwin_token=s3cret-token-0123") and "HttpOnly" in cookie
        assert d.url.endswith("?token=s3cret-token-0123")
        with pytest.raises(InvalidStatus):
            _ws(d.port, f"http://127.0.0.1:{d.port}")  # same origin but no token
        _ws(d.port, f"http://127.0.0.1:{d.port}", "/?token=s3cret-token-0123")
    finally:
        d.close()


def test_taken_ports_are_errors_naming_address_and_flag(free_tcp_port: int) -> None:
    from loadtwin.commands.serve import BindError, check_tcp_free

    with socket.socket() as s:
        s.bind(("127.0.0.1", free_tcp_port))
        s.listen()
        with pytest.raises(BindError, match=rf"127\.0\.0\.1:{free_tcp_port} \(--http\)"):
            check_tcp_free("127.0.0.1", free_tcp_port, "--http")
