"""The HTTP/1.1 protocol our services are served with: uvicorn's (httptools), except that
a request whose target is in absolute form (``GET http://name/path``) is judged by the name
it gives. As RFC 9112 §3.2.2 says, that authority replaces the ``Host`` header, so a
trusted-host check refuses ``GET http://other.example/v1/skills`` sent with
``Host: 127.0.0.1``. (A module of its own: the class is pickled by reference when uvicorn
starts several worker processes.)"""

import httptools
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


class TargetAuthorityProtocol(HttpToolsProtocol):
    def on_headers_complete(self) -> None:
        if not self.url.startswith(b"/") and self.url != b"*":
            self.headers[:] = [(n, v) for n, v in self.headers if n != b"host"] + [(b"host", _authority(self.url))]
        super().on_headers_complete()


def _authority(target: bytes) -> bytes:
    """``host[:port]`` of an absolute-form target; the target itself where it names none
    (the authority form of CONNECT, or a malformed one): never a trusted name by accident."""
    try:
        parsed = httptools.parse_url(target)
    except httptools.HttpParserInvalidURLError:
        return target
    if not parsed.host:
        return target
    return parsed.host + (b":%d" % parsed.port if parsed.port else b"")
