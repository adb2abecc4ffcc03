"""The archive service's FastAPI application: wiring, errors and the transaction helpers."""

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.middleware.trustedhost import TrustedHostMiddleware
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from codesharp import __version__
from codesharp_archive import crud
from codesharp_archive.db import WRITE_OPTION, make_engine, make_sessionmaker
from codesharp_archive.security import GuardMiddleware, NonceLedger
from codesharp_archive.settings import ArchiveSettings


class Store:
    """The service's database handle: one transaction per read or write.

    Rendered read responses are cached per process, keyed by request and by the archive
    revision that every committed write advances, so a cached answer is never served
    after a write has changed what it would contain (also across server processes).
    """

    def __init__(self, factory: sessionmaker[Session], cache_entries: int = 512):
        self.factory = factory
        self._cache: OrderedDict[Hashable, tuple[int, bytes]] = OrderedDict()
        self._cache_entries = cache_entries
        self._lock = threading.Lock()
        self._key_locks = [threading.Lock() for _ in range(64)]

    def read_cached(
        self, key: Hashable, render: Callable[[Any], bytes], fn: Callable[..., Any], *args: Any, **kwargs: Any
    ) -> tuple[int, bytes]:
        """(revision, rendered answer of ``fn``), from the cache while the revision holds.

        One thread per key computes a stale entry while the others wait for its result,
        so a write does not send every concurrent reader to the database at once.
        """
        with self.factory() as session:
            current = crud.revision(session)
            if (hit := self._cached(key, current)) is not None:
                return hit
            with self._key_locks[hash(key) % len(self._key_locks)]:
                if (hit := self._cached(key, current)) is not None:
                    return hit
                entry = (current, render(fn(session, *args, **kwargs)))
                with self._lock:
                    self._cache[key] = entry
                    self._cache.move_to_end(key)
                    while len(self._cache) > self._cache_entries:
                        self._cache.popitem(last=False)
                return entry

    def _cached(self, key: Hashable, revision: int) -> tuple[int, bytes] | None:
        """The cached entry for ``key`` if it is at least as new as ``revision``."""
        with self._lock:
            hit = self._cache.get(key)
        return hit if hit is not None and hit[0] >= revision else None

    def read(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        with self.factory() as session:
            return fn(session, *args, **kwargs)

    def write(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``fn`` in one write transaction: committed whole or rolled back whole."""
        with self.factory() as session:
            session.connection(execution_options={WRITE_OPTION: True})
            result = fn(session, *args, **kwargs)
            session.commit()
            return result


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "body"
        parts.append(f"{where}: {error.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(crud.ArchiveError)
    async def archive_error(_request: Request, exc: crud.ArchiveError):
        return JSONResponse({"detail": exc.message}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, exc: RequestValidationError):
        return JSONResponse(
            {"detail": _validation_message(exc), "errors": _plain_errors(exc)}, status_code=422
        )

    @app.exception_handler(IntegrityError)
    async def integrity_error(_request: Request, _exc: IntegrityError):
        return JSONResponse(
            {"detail": "the write conflicts with a concurrent write of the same record; retry it"},
            status_code=409,
        )

    @app.exception_handler(DataError)
    async def unstorable(_request: Request, exc: DataError):
        reason = str(exc.orig).splitlines()[0] if exc.orig else "invalid value"
        return JSONResponse({"detail": f"a value in the request cannot be stored: {reason}"}, status_code=422)

    @app.exception_handler(OperationalError)
    async def busy(_request: Request, _exc: OperationalError):
        return JSONResponse(
            {"detail": "the database is busy or unreachable; retry shortly"},
            status_code=503,
            headers={"Retry-After": "1"},
        )


def _plain_errors(exc: RequestValidationError) -> list[dict[str, Any]]:
    return [
        {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
        for e in exc.errors()
    ]


def create_app(settings: ArchiveSettings) -> FastAPI:
    """The archive app for ``settings``. The database must already be migrated."""
    from codesharp_archive.routes import records, skills, system

    engine = make_engine(settings.db)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        engine.dispose()

    app = FastAPI(
        title="codesharp archive",
        version=__version__,
        description="The SQL-backed skill archive of a CODE-SHARP run. Reads are open; writes are signed "
        "(X-Codesharp-Signature, as the typed client does) or, by hand, carry 'Authorization: Bearer "
        "<CODESHARP_ARCHIVE_TOKEN>'.",
        lifespan=lifespan,
    )
    app.state.engine = engine
    app.state.store = Store(make_sessionmaker(engine))
    app.state.token = settings.token.get_secret_value() if settings.token else None
    app.state.required_key_id = settings.require_key_id
    _install_error_handlers(app)
    for module in (system, skills, records):
        app.include_router(module.router)
    app.add_middleware(
        GuardMiddleware,
        token=app.state.token,
        max_body=settings.max_body_bytes,
        max_import_body=settings.max_import_bytes,
        nonces=NonceLedger(app.state.store.factory, settings.signature_window_s),
    )
    _serve_page(app)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=settings.host_names())  # outermost: checked first
    return app


UI_DIR = Path(__file__).parent / "ui"
# The page loads only its own files and reads only this origin's API: no inline script or
# style, no other origin, no plugins, no framing.
PAGE_POLICY = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
               "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


def _serve_page(app: FastAPI) -> None:
    """The read-only archive page at ``/ui/`` (``/`` redirects there), its static files
    packaged with the service, under a strict Content-Security-Policy."""
    from fastapi.responses import RedirectResponse
    from fastapi.staticfiles import StaticFiles

    app.mount("/ui", StaticFiles(directory=UI_DIR, html=True), name="ui")

    @app.get("/", include_in_schema=False)
    def page() -> RedirectResponse:
        return RedirectResponse("/ui/")

    @app.middleware("http")
    async def page_headers(request, call_next):
        response = await call_next(request)
        if request.url.path == "/" or request.url.path.startswith("/ui"):
            response.headers.update({"Content-Security-Policy": PAGE_POLICY, "X-Content-Type-Options": "nosniff",
                                     "Referrer-Policy": "no-referrer", "Cache-Control": "no-cache"})
        return response


def app_from_env() -> FastAPI:
    """Factory for ``uvicorn --factory`` (multi-worker serving): settings from the env."""
    from codesharp.logs import configure

    configure("archive")  # a worker process of its own
    return create_app(ArchiveSettings())
