"""Typed HTTP client of the archive service, sync and async, on httpx.

Every call has a timeout and transient failures (connection errors, timeouts, 429, 502,
503, 504) are retried a bounded number of times with exponential backoff and jitter
through tenacity. Retrying writes is safe because the archive's writes are idempotent;
records that are keyed by a client key get one generated here when the caller gives none.
An outage longer than the retries can be waited out: with ``patience_s``, a call that ran
out of retries says so (``on_outage``) and starts over until the archive answers again or
the patience is spent.

A client with a token never sends it: it signs each write with a key derived from it
(:mod:`codesharp.clients.signing`), which the archive checks, refusing replays. It also
talks only over connections on which the service first proved it holds the same token
(:mod:`codesharp.clients.identity`): a client of the wrong archive, or of a process that
took the port of a restarted one, fails (retried like an outage) instead of reading from
or writing to it.
"""

import asyncio
import logging
import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import httpx
from pydantic import BaseModel, TypeAdapter
from tenacity import (
    AsyncRetrying,
    Retrying,
    retry_if_exception,
    stop_after_attempt,
    wait_exponential_jitter,
)

from codesharp.clients.identity import AsyncProvingTransport, ProvingTransport
from codesharp.clients.signing import RequestSigner
from codesharp.schemas import archive as s
from codesharp.schemas import evaluations as ev

M = TypeVar("M")
TOKEN_ENV = "CODESHARP_ARCHIVE_TOKEN"
RETRY_STATUSES = {429, 502, 503, 504}


class ArchiveError(Exception):
    """The archive answered with an error; ``detail`` says what was wrong."""

    def __init__(self, status_code: int, detail: str, method: str, path: str):
        super().__init__(f"{method} {path} -> {status_code}: {detail}")
        self.status_code = status_code
        self.detail = detail


class ArchiveUnavailable(ArchiveError):
    """A transient failure that outlasted the retries."""


@dataclass(frozen=True)
class Call(Generic[M]):
    """One REST call and how to parse its answer."""

    method: str
    path: str
    result: Any = None  # a pydantic model class, a TypeAdapter, or None for raw JSON
    params: dict[str, Any] = field(default_factory=dict)
    body: Any = None
    missing_ok: bool = False  # a 404 returns None instead of raising

    def json_body(self) -> Any:
        if isinstance(self.body, BaseModel):
            return self.body.model_dump(mode="json", exclude_unset=False)
        return self.body

    def parse(self, response: httpx.Response) -> M:
        if self.missing_ok and response.status_code == 404:
            return None  # type: ignore[return-value]
        if response.status_code >= 400:
            raise ArchiveError(response.status_code, _detail(response), self.method, self.path)
        data = response.json()
        if self.result is None:
            return data
        if isinstance(self.result, TypeAdapter):
            return self.result.validate_python(data)
        return self.result.model_validate(data)


def _detail(response: httpx.Response) -> str:
    try:
        return str(response.json().get("detail", response.text))
    except ValueError:
        return response.text[:500]


def _transient(exc: BaseException) -> bool:
    if isinstance(exc, httpx.TransportError):
        return True
    return isinstance(exc, _RetryableStatus)


class _RetryableStatus(Exception):
    def __init__(self, response: httpx.Response):
        self.response = response


OUTAGE_PAUSE_S = 10.0
OutageHandler = Callable[["ArchiveUnavailable", float], None]


def _log_outage(error: "ArchiveUnavailable", waited_s: float) -> None:
    logging.getLogger("codesharp.archive").warning(
        "the archive has not answered for %.0f s; waiting: %s", waited_s, error
    )


class _Patience:
    """How long a call waits out an outage, and who hears of it."""

    def __init__(self, patience_s: float, on_outage: OutageHandler | None):
        self.patience_s, self.on_outage = patience_s, on_outage or _log_outage

    def pause(self, error: "ArchiveUnavailable", started: float) -> float:
        """Seconds to wait before the call starts over; raises ``error`` once patience is spent."""
        waited = time.monotonic() - started
        if waited >= self.patience_s:
            raise error
        self.on_outage(error, waited)
        return min(OUTAGE_PAUSE_S, self.patience_s - waited)


@dataclass
class CallTimes:
    """What a client's calls took since :meth:`drain` was last called: reads and writes
    counted apart, with the wall seconds of each kind (concurrent calls each count whole)."""

    reads: int = 0
    writes: int = 0
    read_s: float = 0.0
    write_s: float = 0.0

    def add(self, method: str, seconds: float) -> None:
        """Count one call of HTTP ``method`` (GET: a read, any other: a write) that took
        ``seconds``."""
        if method == "GET":
            self.reads, self.read_s = self.reads + 1, self.read_s + seconds
        else:
            self.writes, self.write_s = self.writes + 1, self.write_s + seconds

    def drain(self) -> "CallTimes":
        """The times so far (this object reset)."""
        taken = CallTimes(self.reads, self.writes, round(self.read_s, 3), round(self.write_s, 3))
        self.reads, self.writes, self.read_s, self.write_s = 0, 0, 0.0, 0.0
        return taken


def _with_key(model: BaseModel) -> BaseModel:
    if getattr(model, "client_key", "set") is None:
        return model.model_copy(update={"client_key": uuid.uuid4().hex})
    return model


def _params(**values: Any) -> dict[str, Any]:
    return {k: v.value if hasattr(v, "value") else v for k, v in values.items() if v is not None}


_versions = TypeAdapter(list[s.VersionPublic])
_embeddings = TypeAdapter(list[s.EmbeddingPublic])
_runs = TypeAdapter(list[s.RunPublic])


class _Endpoints:
    """The archive's REST API as methods; subclasses decide how a :class:`Call` runs
    (each kept in :attr:`times`)."""

    times: CallTimes

    def _run(self, call: Call[Any]) -> Any:  # pragma: no cover - overridden
        raise TypeError("use ArchiveClient or AsyncArchiveClient")

    @staticmethod
    def _follow(list_page, filters: dict[str, Any]) -> Any:  # pragma: no cover - overridden
        raise TypeError("use ArchiveClient or AsyncArchiveClient")

    # every record of a list, following its pages (an iterator, async in the async client)
    def iter_skills(self, **filters: Any):
        """Every skill matching ``filters``."""
        return self._follow(self.list_skills, filters)

    def iter_proposals(self, **filters: Any):
        """Every proposal matching ``filters`` (``order="desc"``: newest first)."""
        return self._follow(self.list_proposals, filters)

    def iter_mutations(self, **filters: Any):
        """Every mutation matching ``filters`` (``skill``, ``iteration``)."""
        return self._follow(self.list_mutations, filters)

    def iter_iterations(self, **filters: Any):
        """Every iteration record."""
        return self._follow(self.list_iterations, filters)

    def iter_checkpoints(self, **filters: Any):
        """Every checkpoint record."""
        return self._follow(self.list_checkpoints, filters)

    # system
    def health(self):
        return self._run(Call("GET", "/healthz", s.Health))

    def ready(self):
        return self._run(Call("GET", "/readyz", s.Health))

    def export(self):
        """The whole archive as one JSON document (a dict)."""
        return self._run(Call("GET", "/v1/export"))

    def import_archive(self, document: dict[str, Any] | s.ArchiveDocument):
        body = document if isinstance(document, s.ArchiveDocument) else s.ArchiveDocument.model_validate(document)
        return self._run(Call("POST", "/v1/import", s.ImportResult, body=body.model_dump(mode="json")))

    # skills
    def list_skills(
        self, *, category=None, iteration=None, max_iteration=None, cursor=None, limit=None, artifacts=False
    ):
        params = _params(
            category=category,
            iteration=iteration,
            max_iteration=max_iteration,
            cursor=cursor,
            limit=limit,
            artifacts=artifacts or None,
        )
        return self._run(Call("GET", "/v1/skills", s.SkillPage, params=params))

    def get_skill(self, name: str, *, artifacts: bool = False):
        return self._run(Call("GET", f"/v1/skills/{name}", s.SkillPublic, params=_params(artifacts=artifacts or None)))

    def find_skill(self, name: str):
        """The skill, or None if the archive has none of that name."""
        return self._run(Call("GET", f"/v1/skills/{name}", s.SkillPublic, missing_ok=True))

    def create_skill(self, skill: s.SkillCreate):
        return self._run(Call("POST", "/v1/skills", s.SkillPublic, body=skill))

    def list_versions(self, name: str, *, artifacts: bool = False):
        return self._run(
            Call("GET", f"/v1/skills/{name}/versions", _versions, params=_params(artifacts=artifacts or None))
        )

    def add_version(self, name: str, version: s.VersionCreate):
        return self._run(Call("POST", f"/v1/skills/{name}/versions", s.VersionPublic, body=version))

    def quarantine_version(self, name: str, version: int, reason: str):
        return self._run(
            Call(
                "PUT",
                f"/v1/skills/{name}/versions/{version}/quarantine",
                s.VersionPublic,
                body=s.QuarantinePut(reason=reason[:2000]),
            )
        )

    def set_elite(self, name: str, version: int):
        return self._run(Call("PUT", f"/v1/skills/{name}/elite", s.SkillPublic, body=s.ElitePut(version=version)))

    def record_success_rates(self, rates: list[s.SuccessRateIn]):
        return self._run(Call("POST", "/v1/success-rates", body=s.SuccessRateBatch(rates=rates)))

    def list_success_rates(self, name: str, *, cursor=None, limit=None):
        return self._run(
            Call(
                "GET",
                f"/v1/skills/{name}/success-rates",
                s.Page[s.SuccessRatePublic],
                params=_params(cursor=cursor, limit=limit),
            )
        )

    def put_embedding(self, name: str, embedding: s.EmbeddingIn):
        return self._run(Call("PUT", f"/v1/skills/{name}/embedding", s.EmbeddingPublic, body=embedding))

    def get_embedding(self, name: str):
        return self._run(Call("GET", f"/v1/skills/{name}/embedding", s.EmbeddingPublic, missing_ok=True))

    def list_embeddings(self):
        return self._run(Call("GET", "/v1/embeddings", _embeddings))

    def graph(self):
        return self._run(Call("GET", "/v1/graph", s.Graph))

    # proposals and mutations
    def create_proposal(self, proposal: s.ProposalCreate):
        return self._run(Call("POST", "/v1/proposals", s.ProposalPublic, body=_with_key(proposal)))

    def update_proposal(self, proposal_id: int, update: s.ProposalUpdate):
        body = update.model_dump(mode="json", exclude_unset=True)
        return self._run(Call("PATCH", f"/v1/proposals/{proposal_id}", s.ProposalPublic, body=body))

    def list_proposals(self, *, status=None, iteration=None, cursor=None, limit=None, order=None):
        params = _params(status=status, iteration=iteration, cursor=cursor, limit=limit, order=order)
        return self._run(Call("GET", "/v1/proposals", s.Page[s.ProposalPublic], params=params))

    def create_mutation(self, mutation: s.MutationCreate):
        return self._run(Call("POST", "/v1/mutations", s.MutationPublic, body=_with_key(mutation)))

    def update_mutation(self, mutation_id: int, update: s.MutationUpdate):
        body = update.model_dump(mode="json", exclude_unset=True)
        return self._run(Call("PATCH", f"/v1/mutations/{mutation_id}", s.MutationPublic, body=body))

    def list_mutations(self, *, skill=None, iteration=None, cursor=None, limit=None):
        params = _params(skill=skill, iteration=iteration, cursor=cursor, limit=limit)
        return self._run(Call("GET", "/v1/mutations", s.Page[s.MutationPublic], params=params))

    # iterations, FM calls, runs, checkpoints
    def upsert_iteration(self, iteration: s.IterationUpsert):
        return self._run(Call("POST", "/v1/iterations", s.IterationPublic, body=iteration))

    def list_iterations(self, *, cursor=None, limit=None):
        return self._run(
            Call("GET", "/v1/iterations", s.Page[s.IterationPublic], params=_params(cursor=cursor, limit=limit))
        )

    def create_fm_call(self, call: s.FMCallCreate):
        return self._run(Call("POST", "/v1/fm-calls", s.FMCallPublic, body=_with_key(call)))

    def list_fm_calls(self, *, role=None, cursor=None, limit=None):
        params = _params(role=role, cursor=cursor, limit=limit)
        return self._run(Call("GET", "/v1/fm-calls", s.Page[s.FMCallPublic], params=params))

    def create_run(self, run: s.RunCreate):
        return self._run(Call("POST", "/v1/runs", s.RunPublic, body=run))

    def update_run(self, run_id: int, status: s.RunStatus):
        return self._run(Call("PATCH", f"/v1/runs/{run_id}", s.RunPublic, body=s.RunUpdate(status=status)))

    def list_runs(self):
        return self._run(Call("GET", "/v1/runs", _runs))

    def create_checkpoint(self, checkpoint: s.CheckpointCreate):
        return self._run(Call("POST", "/v1/checkpoints", s.CheckpointPublic, body=checkpoint))

    def latest_checkpoint(self):
        """The checkpoint with the highest step, or None before the first."""
        return self._run(Call("GET", "/v1/checkpoints/latest", s.CheckpointPublic, missing_ok=True))

    def list_checkpoints(self, *, cursor=None, limit=None):
        return self._run(
            Call("GET", "/v1/checkpoints", s.Page[s.CheckpointPublic], params=_params(cursor=cursor, limit=limit))
        )

    def create_evaluation(self, evaluation: ev.EvaluationCreate):
        return self._run(Call("POST", "/v1/evaluations", ev.EvaluationPublic, body=_with_key(evaluation)))

    def list_evaluations(self, *, benchmark=None, run=None, agent=None, cursor=None, limit=None):
        return self._run(
            Call(
                "GET",
                "/v1/evaluations",
                s.Page[ev.EvaluationPublic],
                params=_params(benchmark=benchmark, run=run, agent=agent, cursor=cursor, limit=limit),
            )
        )

    def create_analysis(self, analysis: ev.AnalysisCreate):
        return self._run(Call("POST", "/v1/analyses", ev.AnalysisPublic, body=_with_key(analysis)))

    def list_analyses(self, *, kind=None, run=None, cursor=None, limit=None):
        return self._run(
            Call(
                "GET",
                "/v1/analyses",
                s.Page[ev.AnalysisPublic],
                params=_params(kind=kind, run=run, cursor=cursor, limit=limit),
            )
        )


def _signer(token: str | None) -> RequestSigner | None:
    return RequestSigner(token) if token else None


def _timeout(seconds: float) -> httpx.Timeout:
    return httpx.Timeout(seconds, connect=min(seconds, 5.0))


def _retry_kwargs(attempts: int, max_wait: float) -> dict[str, Any]:
    return {
        "stop": stop_after_attempt(attempts),
        "wait": wait_exponential_jitter(multiplier=0.1, max=max_wait, jitter=0.1),
        "retry": retry_if_exception(_transient),
        "reraise": True,
    }


def _unavailable(call: Call[Any], exc: BaseException) -> ArchiveUnavailable:
    if isinstance(exc, _RetryableStatus):
        return ArchiveUnavailable(exc.response.status_code, _detail(exc.response), call.method, call.path)
    return ArchiveUnavailable(0, f"{type(exc).__name__}: {exc}", call.method, call.path)


class ArchiveClient(_Endpoints):
    """Blocking client. Use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout: float = 30.0,
        attempts: int = 5,
        max_wait: float = 5.0,
        transport: httpx.BaseTransport | None = None,
        patience_s: float = 0.0,
        on_outage: OutageHandler | None = None,
    ):
        if token and transport is None:
            transport = ProvingTransport(token)
        self._http = httpx.Client(
            base_url=base_url, auth=_signer(token), timeout=_timeout(timeout), transport=transport
        )
        self._retry = _retry_kwargs(attempts, max_wait)
        self._patience = _Patience(patience_s, on_outage)
        self.times = CallTimes()

    def _send(self, call: Call[Any]) -> httpx.Response:
        response = self._http.request(call.method, call.path, params=call.params, json=call.json_body())
        if response.status_code in RETRY_STATUSES:
            raise _RetryableStatus(response)
        return response

    def _run(self, call: Call[Any]) -> Any:
        started = time.monotonic()
        try:
            while True:
                try:
                    return call.parse(Retrying(**self._retry)(self._send, call))
                except (httpx.TransportError, _RetryableStatus) as exc:
                    time.sleep(self._patience.pause(_unavailable(call, exc), started))
        finally:
            self.times.add(call.method, time.monotonic() - started)

    @staticmethod
    def _follow(list_page, filters: dict[str, Any]) -> Iterator[Any]:
        cursor = None
        while True:
            page = list_page(cursor=cursor, **filters)
            yield from page.items
            if page.next_cursor is None:
                return
            cursor = page.next_cursor

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "ArchiveClient":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class AsyncArchiveClient(_Endpoints):
    """Asyncio client: every endpoint method returns an awaitable."""

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout: float = 30.0,
        attempts: int = 5,
        max_wait: float = 5.0,
        transport: httpx.AsyncBaseTransport | None = None,
        patience_s: float = 0.0,
        on_outage: OutageHandler | None = None,
    ):
        if token and transport is None:
            transport = AsyncProvingTransport(token)
        self._http = httpx.AsyncClient(
            base_url=base_url, auth=_signer(token), timeout=_timeout(timeout), transport=transport
        )
        self._retry = _retry_kwargs(attempts, max_wait)
        self._patience = _Patience(patience_s, on_outage)
        self.times = CallTimes()

    async def _send(self, call: Call[Any]) -> httpx.Response:
        response = await self._http.request(call.method, call.path, params=call.params, json=call.json_body())
        if response.status_code in RETRY_STATUSES:
            raise _RetryableStatus(response)
        return response

    async def _run(self, call: Call[Any]) -> Any:
        started = time.monotonic()
        try:
            while True:
                try:
                    return call.parse(await AsyncRetrying(**self._retry)(self._send, call))
                except (httpx.TransportError, _RetryableStatus) as exc:
                    await asyncio.sleep(self._patience.pause(_unavailable(call, exc), started))
        finally:
            self.times.add(call.method, time.monotonic() - started)

    @staticmethod
    async def _follow(list_page, filters: dict[str, Any]) -> AsyncIterator[Any]:
        cursor = None
        while True:
            page = await list_page(cursor=cursor, **filters)
            for item in page.items:
                yield item
            if page.next_cursor is None:
                return
            cursor = page.next_cursor

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> "AsyncArchiveClient":
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.aclose()
