"""``codesharp archive``: serve, migrate, export and import the skill archive."""

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from codesharp.clients.archive import TOKEN_ENV, ArchiveClient, ArchiveError
from codesharp.logs import logger
from codesharp.schemas.archive import ArchiveDocument

_log = logger("archive")

DB_HELP = "database URL: sqlite:///PATH/archive.db or postgresql+psycopg://USER@HOST:PORT/DB"


def register(subparsers) -> None:
    archive = subparsers.add_parser("archive", help="the SQL-backed skill archive service")
    commands = archive.add_subparsers(dest="archive_command", metavar="ACTION")
    commands.required = True

    serve = commands.add_parser("serve", help="migrate the database, then serve the REST API")
    serve.add_argument("--db", default=os.environ.get("CODESHARP_ARCHIVE_DB"), help=DB_HELP)
    serve.add_argument("--host", default="127.0.0.1", help="address to bind")
    serve.add_argument("--port", type=int, default=8600, help="port (0 picks a free one)")
    serve.add_argument("--workers", type=int, default=1, help="server processes")
    serve.add_argument(
        "--log-level",
        default="warning",
        choices=["debug", "info", "warning", "error"],
        help="the HTTP server's log level",
    )
    serve.add_argument(
        "--port-file",
        type=Path,
        help="write the bound port here once listening (with --port 0: no pick-then-bind race)",
    )
    serve.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one exits (codesharp run uses it)",
    )
    serve.set_defaults(func=serve_command)

    migrate = commands.add_parser("migrate", help="apply the schema migrations and exit")
    migrate.add_argument("--db", required=True, help=DB_HELP)
    migrate.set_defaults(func=migrate_command)

    export = commands.add_parser("export", help="write the whole archive as one JSON document")
    _add_source(export)
    export.add_argument("--output", "-o", type=Path, help="file to write (default: stdout)")
    export.set_defaults(func=export_command)

    load = commands.add_parser("import", help="merge an exported JSON document into an archive")
    load.add_argument("file", type=Path, help="a document written by 'codesharp archive export'")
    _add_source(load)
    load.set_defaults(func=import_command)


def _add_source(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--url", help=f"a running archive service (writes use ${TOKEN_ENV})")
    where.add_argument("--db", help=DB_HELP)


def _fail(message: str) -> int:
    print(f"codesharp archive: {message}", file=sys.stderr)
    return 2


def serve_command(args: argparse.Namespace) -> int:
    import uvicorn

    # deferred: the archive's SQLAlchemy, FastAPI and uvicorn load only when the command runs
    from codesharp.http_protocol import TargetAuthorityProtocol
    from codesharp_archive.app import create_app
    from codesharp_archive.db import DatabaseURLError
    from codesharp_archive.migrate import upgrade
    from codesharp_archive.settings import ArchiveSettings

    if not args.db:
        return _fail(f"--db is required ({DB_HELP})")
    try:
        settings = ArchiveSettings(db=args.db, host=args.host, port=args.port)
        settings.check_bind()
        upgrade(settings.db)
    except (ValueError, ValidationError, DatabaseURLError) as error:
        return _fail(str(error))
    except Exception as error:  # noqa: BLE001 - unreachable database, bad credentials...
        return _fail(f"cannot open {args.db}: {type(error).__name__}: {error}")
    if args.workers > 1 and args.port == 0:
        return _fail("--workers > 1 needs an explicit --port")
    for warning in settings.warnings():
        _log.warning(warning)
    if args.exit_with_parent:
        _exit_with_parent()
    if args.workers > 1:
        os.environ["CODESHARP_ARCHIVE_DB"] = settings.db
        _announce(args, args.port)
        uvicorn.run(
            "codesharp_archive.app:app_from_env",
            factory=True,
            host=args.host,
            port=args.port,
            workers=args.workers,
            log_level=args.log_level,
            log_config=None,
            http=TargetAuthorityProtocol,
        )
        return 0
    try:
        listening = _listen(args.host, args.port)
    except OSError as error:
        return _fail(f"cannot listen on {args.host}:{args.port}: {error}")
    _announce(args, listening.getsockname()[1])
    config = uvicorn.Config(
        create_app(settings),
        log_level=args.log_level,
        log_config=None,  # our log handler
        http=TargetAuthorityProtocol,
    )
    uvicorn.Server(config).run(sockets=[listening])
    return 0


def _listen(host: str, port: int) -> socket.socket:
    """A listening socket this process bound itself (``port`` 0: a free one)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    listening = socket.socket(family, socket.SOCK_STREAM)
    listening.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listening.bind((host, port))
    listening.listen(2048)
    listening.set_inheritable(True)
    return listening


def _announce(args: argparse.Namespace, port: int) -> None:
    from sqlalchemy.engine import make_url

    _log.info("serving %s on http://%s:%d", make_url(args.db).render_as_string(hide_password=True), args.host, port)
    if args.port_file:
        partial = args.port_file.with_name(f"{args.port_file.name}.{os.getpid()}.tmp")
        partial.write_text(str(port))
        partial.replace(args.port_file)


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """SIGTERM this process (a graceful stop) once its parent is gone, even killed -9."""
    import signal
    import threading

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def migrate_command(args: argparse.Namespace) -> int:
    # deferred: the archive's SQLAlchemy, FastAPI and uvicorn load only when the command runs
    from codesharp_archive.migrate import upgrade

    try:
        upgrade(args.db)
    except Exception as error:  # noqa: BLE001
        return _fail(f"cannot migrate {args.db}: {type(error).__name__}: {error}")
    print(f"codesharp archive: {args.db} is at the newest schema", file=sys.stderr)
    return 0


def _direct_store(db: str):
    # deferred: the archive's SQLAlchemy, FastAPI and uvicorn load only when the command runs
    from codesharp_archive.db import make_engine
    from codesharp_archive.migrate import upgrade
    from codesharp_archive.store import Store

    upgrade(db)
    return Store(make_engine(db))


def export_command(args: argparse.Namespace) -> int:
    # deferred: the archive's SQLAlchemy loads only when the command runs
    from codesharp_archive import transfer

    try:
        if args.url:
            with ArchiveClient(args.url) as client:
                document = client.export()
        else:
            document = _direct_store(args.db).read(transfer.export_archive)
    except ArchiveError as error:
        return _fail(str(error))
    text = json.dumps(document, default=str, indent=1)
    if args.output:
        args.output.write_text(text)
    else:
        print(text)
    return 0


def import_command(args: argparse.Namespace) -> int:
    # deferred: the archive's SQLAlchemy loads only when the command runs
    from codesharp_archive import transfer

    # deferred: the archive's SQLAlchemy, FastAPI and uvicorn load only when the command runs
    from codesharp_archive.crud import common

    try:
        document = ArchiveDocument.model_validate_json(args.file.read_bytes())
    except OSError as error:
        return _fail(f"cannot read {args.file}: {error}")
    except ValidationError as error:
        return _fail(f"{args.file} is not an archive document: {error}")
    try:
        if args.url:
            with ArchiveClient(args.url, os.environ.get(TOKEN_ENV)) as client:
                result = client.import_archive(document).model_dump()
        else:
            result = _direct_store(args.db).write(transfer.import_archive, document)
    except (ArchiveError, common.ArchiveError) as error:
        return _fail(str(getattr(error, "message", error)))
    print(json.dumps(result))
    return 0
