"""A scriptable stand-in for an OpenAI-compatible chat server, for tests and benchmarks.

It speaks ``POST /v1/chat/completions`` over real HTTP. Each request takes the next
scripted :class:`Step` (or, when the script is empty, the ``responder``'s step or the
default reply): an answer after a
delay, an HTTP error with an optional ``Retry-After``, a hang, truncated JSON, empty
choices, or an enormous answer. It is not a model: it only says what it is told to.
"""

import asyncio
import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route


@dataclass
class Step:
    kind: str = "reply"  # reply | error | hang | truncated | empty | huge
    content: str = "ok"
    reasoning: str | None = None
    delay_s: float = 0.0
    status: int = 500
    retry_after: float | None = None
    size: int = 0
    finish_reason: str = "stop"
    """``length``: the answer was cut at ``max_tokens`` (as servers say it)."""


@dataclass
class FakeFM:
    """The script and what the server saw."""

    default: Step = field(default_factory=Step)
    responder: Callable[[dict], Step] | None = None  # answers by request when the script is empty
    script: deque = field(default_factory=deque)
    requests: list = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def push(self, *steps: Step) -> None:
        with self._lock:
            self.script.extend(steps)

    def next_step(self, body: dict) -> Step:
        with self._lock:
            self.requests.append({"at": time.monotonic(), "body": body})
            if self.script:
                return self.script.popleft()
        return self.responder(body) if self.responder else self.default

    def app(self) -> Starlette:
        async def completions(request: Request) -> Response:
            body = json.loads(await request.body())
            step = self.next_step(body)
            await asyncio.sleep(step.delay_s)
            if step.kind == "error":
                headers = {"Retry-After": str(step.retry_after)} if step.retry_after is not None else {}
                return JSONResponse(
                    {"error": {"message": "scripted failure"}}, status_code=step.status, headers=headers
                )
            if step.kind == "hang":  # until the client gives up
                while not await request.is_disconnected():
                    await asyncio.sleep(0.05)
                return Response(status_code=499)
            if step.kind == "truncated":
                return Response('{"choices": [{"message": {"content": "cut o', media_type="application/json")
            if step.kind == "empty":
                return JSONResponse({"choices": [], "model": body.get("model")})
            content = "x" * step.size if step.kind == "huge" else step.content
            message = {"role": "assistant", "content": content}
            if step.reasoning is not None:
                message["reasoning_content"] = step.reasoning
            words = sum(len(m.get("content", "").split()) for m in body.get("messages", []))
            return JSONResponse(
                {
                    "id": f"fake-{len(self.requests)}",
                    "object": "chat.completion",
                    "model": body.get("model"),
                    "choices": [{"index": 0, "message": message, "finish_reason": step.finish_reason}],
                    "usage": {
                        "prompt_tokens": words,
                        "completion_tokens": len(content.split()),
                        "total_tokens": words + len(content.split()),
                    },
                }
            )

        return Starlette(routes=[Route("/v1/chat/completions", completions, methods=["POST"])])
