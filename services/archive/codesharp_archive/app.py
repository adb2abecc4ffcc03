"""The archive service's FastAPI application: wiring, error answers, and the page."""

from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.middleware.trustedhost import TrustedHostMiddleware

from codesharp import __version__
from codesharp.logs import configure
from codesharp_archive.crud import common
from codesharp_archive.crud.skill_page import RenderedSkills
from codesharp_archive.db import make_engine
from codesharp_archive.routes import records, skills, system
from codesharp_archive.security import GuardMiddleware, NonceLedger, Replayed
from codesharp_archive.settings import ArchiveSettings
from codesharp_archive.store import Store


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "body"
        parts.append(f"{where}: {error.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(common.ArchiveError)
    async def archive_error(_request: Request, exc: common.ArchiveError):
        return JSONResponse({"detail": exc.message}, status_code=exc.status_code)

    @app.exception_handler(Replayed)
    async def replayed(_request: Request, exc: Replayed):
        return JSONResponse({"detail": exc.message}, status_code=401, headers={"WWW-Authenticate": "Bearer"})

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, exc: RequestValidationError):
        return JSONResponse({"detail": _validation_message(exc), "errors": _plain_errors(exc)}, status_code=422)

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
    return [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()]


def create_app(settings: ArchiveSettings) -> FastAPI:
    """The archive app for ``settings``. The database must already be migrated."""

    engine = make_engine(settings.db)
    store = Store(engine, nonces=NonceLedger(settings.signature_window_s))

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        store.close()
        engine.dispose()

    app = FastAPI(
        title="codesharp archive",
        version=__version__,
        description="The SQL-backed skill archive of a CODE-SHARP run. Reads are open; writes are signed "
        "(X-Codesharp-Signature, as the typed client does) or, where the server allows it "
        "(CODESHARP_ARCHIVE_BEARER=1), carry 'Authorization: Bearer <CODESHARP_ARCHIVE_TOKEN>'.",
        lifespan=lifespan,
        docs_url="/docs" if settings.docs else None,
        redoc_url="/redoc" if settings.docs else None,
    )
    app.state.engine = engine
    app.state.store = store
    app.state.rendered_skills = RenderedSkills()
    app.state.token = settings.token.get_secret_value() if settings.token else None
    app.state.required_key_id = settings.require_key_id
    _install_error_handlers(app)
    for module in (system, skills, records):
        app.include_router(module.router)
    app.add_middleware(
        GuardMiddleware,
        token=app.state.token,
        bearer=settings.bearer,
        max_body=settings.max_body_bytes,
        max_import_body=settings.max_import_bytes,
        store=store,
    )
    _serve_page(app)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=settings.host_names())  # outermost: checked first
    return app


UI_DIR = Path(__file__).parent / "ui"
# The page loads only its own files and reads only this origin's API: no inline script or
# style, no other origin, no plugins, no framing.
PAGE_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
    "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)


def _serve_page(app: FastAPI) -> None:
    """The read-only archive page at ``/ui/`` (``/`` redirects there), its static files
    packaged with the service, under a strict Content-Security-Policy."""
    from fastapi.responses import RedirectResponse
    from fastapi.staticfiles import StaticFiles

    app.mount("/ui", StaticFiles(directory=UI_DIR, html=True), name="ui")

    @app.get("/", include_in_schema=False)
    def page() -> RedirectResponse:
        return RedirectResponse("/ui/")

    app.add_middleware(PageHeaders)


class PageHeaders:
    """The page's security headers on its answers (a plain ASGI middleware: the API's
    answers pass through untouched, at no cost)."""

    HEADERS = [
        (b"content-security-policy", PAGE_POLICY.encode()),
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"cache-control", b"no-cache"),
    ]
    NAMES = frozenset(name for name, _ in HEADERS)

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        path = scope.get("path", "")
        if scope["type"] != "http" or not (path == "/" or path.startswith("/ui")):
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                kept = [(n, v) for n, v in message.get("headers", []) if n.lower() not in self.NAMES]
                message = {**message, "headers": kept + self.HEADERS}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def app_from_env() -> FastAPI:
    """Factory for ``uvicorn --factory`` (multi-worker serving): settings from the env."""

    configure("archive")  # a worker process of its own
    return create_app(ArchiveSettings())
