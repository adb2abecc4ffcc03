"""Serve an ASGI app on loopback from a background thread (tests, benchmarks, fakes)."""

import socket
import threading
import time


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ThreadedServer:
    """``with ThreadedServer(app) as server: server.url``: uvicorn on 127.0.0.1 (on ``port``,
    or a free one)."""

    def __init__(self, app, start_timeout_s: float = 30.0, port: int | None = None):
        import uvicorn

        # deferred: uvicorn loads only when a server starts
        from codesharp.http_protocol import TargetAuthorityProtocol

        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.start_timeout_s = start_timeout_s
        self.server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", http=TargetAuthorityProtocol)
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "ThreadedServer":
        self.thread.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the local server did not start")
            time.sleep(0.01)
        return self

    def __exit__(self, *_exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=15)
