"""An asyncio client for OpenAI-compatible chat-completions servers (vLLM, Ollama, hosted).

Per role: base URL, model, temperature, max tokens. Per call: a long read timeout and an
overall deadline; bounded retries with exponential backoff and jitter (tenacity) on 429
(honouring ``Retry-After``), 5xx, timeouts, connection errors, truncated or empty answers;
at most ``concurrency`` calls in flight. The reasoning is kept apart from the answer
(``reasoning_content`` or ``reasoning``, and ``<think>`` blocks in the content). Tokens are
counted against a per-run budget; a response cache keyed by model, messages, parameters
and the call's slot means a rerun or resume never pays twice for the same call; every call
is recorded (role, tokens, latency, cache hit, error) through ``recorder``.
"""

import asyncio
import hashlib
import json
import os
import sqlite3
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
from tenacity import AsyncRetrying, RetryCallState, retry_if_exception_type, stop_after_attempt, stop_after_delay
from tenacity.wait import wait_exponential_jitter

from codesharp.fm.parsers import split_reasoning
from codesharp.schemas.archive import FMCallCreate

Messages = list[dict[str, str]]
Recorder = Callable[[FMCallCreate], Awaitable[Any]]


@dataclass(frozen=True)
class RoleSettings:
    """Where and how one role asks: an OpenAI-compatible ``base_url`` (ending in ``/v1``)."""

    base_url: str
    model: str
    temperature: float = 0.6
    max_tokens: int = 32768
    api_key_env: str = "OPENAI_API_KEY"

    def __post_init__(self):
        if not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"FM base URL {self.base_url!r} must start with http:// or https://")
        if not self.model:
            raise ValueError("FM model name is empty; pass --fm-model NAME")
        if not 0 <= self.temperature <= 2 or self.max_tokens < 1:
            raise ValueError("FM temperature must be in [0, 2] and max_tokens positive")


@dataclass
class Completion:
    """One FM answer: its content and reasoning text, the model that gave it, tokens in and
    out, its latency and whether the response cache served it."""

    content: str
    reasoning: str
    model: str
    tokens_in: int = 0
    tokens_out: int = 0
    latency_s: float = 0.0
    cached: bool = False
    finish_reason: str | None = None
    """The server's word for why the answer ended: ``length`` is cut at ``max_tokens``."""


class FMError(RuntimeError):
    """No usable answer: retries exhausted, deadline passed, or the server refused."""


class BudgetExhausted(FMError):
    """The run's token budget is spent; the run should stop cleanly."""


@dataclass
class TokenBudget:
    """Tokens (prompt + completion) a run may spend; ``limit`` None means unlimited."""

    limit: int | None = None
    spent: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def check(self) -> None:
        """Raise BudgetExhausted once the budget is spent."""
        if self.limit is not None and self.spent >= self.limit:
            raise BudgetExhausted(f"the token budget of {self.limit} is spent ({self.spent} used); raise it to go on")

    def add(self, tokens: int) -> None:
        """Count ``tokens`` as spent (thread-safe)."""
        with self._lock:
            self.spent += tokens


class ResponseCache:
    """Answers by request key, in one SQLite file (safe across threads and processes)."""

    def __init__(self, path: str):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.path = path
        with self._connect() as db:
            db.execute("CREATE TABLE IF NOT EXISTS answers (key TEXT PRIMARY KEY, value TEXT NOT NULL)")

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, timeout=30)
        db.execute("PRAGMA journal_mode=WAL")
        return db

    def get(self, key: str) -> dict | None:
        """The answer stored under ``key``, or None."""
        with self._connect() as db:
            row = db.execute("SELECT value FROM answers WHERE key = ?", (key,)).fetchone()
        return json.loads(row[0]) if row else None

    def put(self, key: str, value: dict) -> None:
        """Store ``value`` as the answer under ``key`` (replacing one stored before)."""
        with self._connect() as db:
            db.execute("INSERT OR REPLACE INTO answers VALUES (?, ?)", (key, json.dumps(value)))


def request_key(params: dict[str, Any], slot: str) -> str:
    """The response cache's key of a request: a hash of its parameters and its ``slot``
    (where in the run it is asked), so a replayed run gets the same answer at the same
    place."""
    return hashlib.sha256(json.dumps({**params, "slot": slot}, sort_keys=True).encode()).hexdigest()


class _Retryable(Exception):
    def __init__(self, message: str, retry_after: float | None = None):
        super().__init__(message)
        self.retry_after = retry_after


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return max(0.0, float(value)) if value is not None else None
    except ValueError:
        return None


class _Wait:
    """``Retry-After`` when the server gives one (up to ``retry_after_cap``), else
    exponential backoff with jitter."""

    def __init__(self, initial: float, maximum: float, retry_after_cap: float = 300.0):
        self.backoff = wait_exponential_jitter(multiplier=initial, max=maximum)
        self.retry_after_cap = retry_after_cap

    def __call__(self, state: RetryCallState) -> float:
        error = state.outcome.exception() if state.outcome else None
        if isinstance(error, _Retryable) and error.retry_after is not None:
            return min(error.retry_after, self.retry_after_cap)
        return self.backoff(state)


class ChatClient:
    """Chat completions for the FM roles. Use ``async with`` or call :meth:`aclose`."""

    def __init__(
        self,
        roles: dict[str, RoleSettings],
        *,
        concurrency: int = 16,
        attempts: int = 5,
        read_timeout_s: float = 900.0,
        deadline_s: float = 3600.0,
        backoff_s: float = 1.0,
        max_backoff_s: float = 60.0,
        max_answer_bytes: int = 8 * 1024 * 1024,
        budget: TokenBudget | None = None,
        cache: ResponseCache | None = None,
        recorder: Recorder | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ):
        if "default" not in roles:
            raise ValueError("FM settings need a 'default' role (used by roles without their own)")
        self.roles = roles
        self.attempts, self.deadline_s = attempts, deadline_s
        self.wait = _Wait(backoff_s, max_backoff_s)
        self.max_answer_bytes = max_answer_bytes
        self.budget = budget or TokenBudget()
        self.cache = cache
        self.recorder = recorder
        self._limit = asyncio.Semaphore(concurrency)
        self._http = httpx.AsyncClient(
            timeout=httpx.Timeout(read_timeout_s, connect=15.0, write=60.0, pool=deadline_s),
            limits=httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency),
            transport=transport,
        )

    async def __aenter__(self) -> "ChatClient":
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    def settings(self, role: str) -> RoleSettings:
        return self.roles.get(role) or self.roles["default"]

    async def complete(
        self, role: str, messages: Messages, *, slot: str = "", iteration: int | None = None
    ) -> Completion:
        """One chat completion for ``role``. ``slot`` names the call within the run (for
        example ``"it3/proposal7"``) so identical prompts in different slots get their own
        answers, while the same slot on resume is served from the cache."""
        settings = self.settings(role)
        params = {
            "model": settings.model,
            "messages": messages,
            "temperature": settings.temperature,
            "max_tokens": settings.max_tokens,
        }
        key = request_key(params, slot)
        started = time.perf_counter()
        cached = self.cache.get(key) if self.cache else None
        if cached is not None:
            completion = Completion(**{**cached, "cached": True, "latency_s": time.perf_counter() - started})
            await self._record(role, key, settings, completion, iteration=iteration)
            return completion
        try:
            self.budget.check()
            async with self._limit:
                completion = await asyncio.wait_for(self._with_retries(settings, params), self.deadline_s)
        except (TimeoutError, FMError) as error:
            failure = (
                error
                if isinstance(error, FMError)
                else FMError(f"no answer within the {self.deadline_s:.0f} s deadline")
            )
            failed = Completion("", "", settings.model, latency_s=time.perf_counter() - started)
            await self._record(role, key, settings, failed, iteration=iteration, error=str(failure))
            raise failure from None
        completion.latency_s = time.perf_counter() - started
        self.budget.add(completion.tokens_in + completion.tokens_out)
        if self.cache:
            self.cache.put(key, {k: v for k, v in completion.__dict__.items() if k not in ("cached", "latency_s")})
        await self._record(role, key, settings, completion, iteration=iteration)
        return completion

    async def _with_retries(self, settings: RoleSettings, params: dict) -> Completion:
        retrying = AsyncRetrying(
            retry=retry_if_exception_type(_Retryable),
            stop=stop_after_attempt(self.attempts) | stop_after_delay(self.deadline_s),
            wait=self.wait,
            reraise=True,
        )
        try:
            return await retrying(self._post, settings, params)
        except _Retryable as error:
            raise FMError(f"{settings.base_url}: no usable answer after {self.attempts} attempts: {error}") from None

    async def _post(self, settings: RoleSettings, params: dict) -> Completion:
        headers = {"Content-Type": "application/json"}
        if key := os.environ.get(settings.api_key_env):
            headers["Authorization"] = f"Bearer {key}"
        url = settings.base_url.rstrip("/") + "/chat/completions"
        try:
            async with self._http.stream("POST", url, json=params, headers=headers) as response:
                body = await self._read_capped(response)
        except httpx.TimeoutException as error:
            raise _Retryable(f"timed out ({type(error).__name__})") from None
        except httpx.TransportError as error:
            raise _Retryable(f"connection failed: {type(error).__name__}: {error}") from None
        if response.status_code == 429 or response.status_code >= 500:
            raise _Retryable(f"HTTP {response.status_code}", _retry_after(response))
        if response.status_code >= 400:
            raise FMError(
                f"{url} refused the request: HTTP {response.status_code}: {body[:300].decode(errors='replace')}"
            )
        return self._completion(settings, params, body)

    async def _read_capped(self, response: httpx.Response) -> bytes:
        chunks, size = [], 0
        async for chunk in response.aiter_bytes():
            size += len(chunk)
            if size > self.max_answer_bytes:
                raise FMError(f"the answer is larger than {self.max_answer_bytes} bytes; lower max_tokens")
            chunks.append(chunk)
        return b"".join(chunks)

    @staticmethod
    def _completion(settings: RoleSettings, params: dict, body: bytes) -> Completion:
        try:
            data = json.loads(body)
        except ValueError:
            raise _Retryable("the answer is not complete JSON (truncated?)") from None
        choices = data.get("choices") if isinstance(data, dict) else None
        if not choices or not isinstance(choices[0], dict) or not isinstance(choices[0].get("message"), dict):
            raise _Retryable("the answer has no choices")
        message = choices[0]["message"]
        finish_reason = choices[0].get("finish_reason")
        finish_reason = str(finish_reason) if finish_reason is not None else None
        content, inline_reasoning = split_reasoning(str(message.get("content") or ""))
        reasoning = str(message.get("reasoning_content") or message.get("reasoning") or "")
        reasoning = "\n\n".join(r for r in (reasoning, inline_reasoning) if r)
        if not content.strip() and finish_reason != "length":  # cut at max_tokens: asking again would be cut too
            raise _Retryable("the answer is empty")
        usage = data.get("usage") or {}
        prompt_chars = sum(len(m.get("content", "")) for m in params["messages"])
        return Completion(
            content=content,
            reasoning=reasoning,
            model=str(data.get("model") or settings.model),
            tokens_in=int(usage.get("prompt_tokens") or prompt_chars // 4),
            tokens_out=int(usage.get("completion_tokens") or (len(content) + len(reasoning)) // 4),
            finish_reason=finish_reason,
        )

    async def _record(
        self,
        role: str,
        key: str,
        settings: RoleSettings,
        completion: Completion,
        *,
        iteration: int | None,
        error: str | None = None,
    ) -> None:
        if self.recorder is None:
            return
        await self.recorder(
            FMCallCreate(
                role=role,
                model=completion.model or settings.model,
                prompt_hash=key,
                request={
                    "base_url": settings.base_url,
                    "temperature": settings.temperature,
                    "max_tokens": settings.max_tokens,
                },
                response=completion.content[:1_000_000] or None,
                reasoning=completion.reasoning[:1_000_000] or None,
                tokens_in=0 if completion.cached else completion.tokens_in,
                tokens_out=0 if completion.cached else completion.tokens_out,
                latency_s=completion.latency_s,
                cache_hit=completion.cached,
                error=error,
                iteration=iteration,
            )
        )


def archive_recorder(client) -> Recorder:
    """Record FM calls through an :class:`~codesharp.clients.archive.AsyncArchiveClient`."""

    async def record(call: FMCallCreate) -> None:
        await client.create_fm_call(call)

    return record
