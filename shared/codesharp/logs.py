"""Logging of every component: the standard ``logging`` module, one line per event.

:func:`configure` sets up a process once (the CLI for its command, each Ray actor for its
role): records go to stderr, as text, or as JSON lines when ``CODESHARP_LOG_FORMAT=json``
(time, level, logger, component, message, and the event's context where it applies: run,
iteration, skill, phase, event); the level of our loggers is ``CODESHARP_LOG_LEVEL``
(default INFO), other libraries log warnings and errors only (the archive's HTTP server,
uvicorn, keeps the level its ``--log-level`` sets).
Components log to their own logger (``codesharp.<component>``) and pass the context as
``extra``: ``log.info("accepted", extra={"iteration": 3, "skill": "MineWood"})``.
"""

import json
import logging
import os
import sys
import time

FORMAT_ENV, LEVEL_ENV = "CODESHARP_LOG_FORMAT", "CODESHARP_LOG_LEVEL"
CONTEXT = ("run", "iteration", "skill", "phase", "event")


def _context(record: logging.LogRecord) -> dict:
    return {key: getattr(record, key) for key in CONTEXT if getattr(record, key, None) is not None}


class JsonLines(logging.Formatter):
    def __init__(self, component: str):
        super().__init__()
        self.component = component

    def format(self, record: logging.LogRecord) -> str:
        line = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "component": self.component,
            "message": record.getMessage(),
            **_context(record),
        }
        if record.exc_info:
            line["error"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str)


class Text(logging.Formatter):
    def __init__(self, component: str):
        super().__init__("%(asctime)s %(levelname)s %(name)s: %(message)s")
        self.component = component

    def format(self, record: logging.LogRecord) -> str:
        context = " ".join(f"{key}={value}" for key, value in _context(record).items())
        return super().format(record) + (f" [{context}]" if context else "")


def configure(component: str, default_level: str = "INFO", stream=None) -> None:
    """This process's logging for ``component`` (idempotent per component)."""
    root = logging.getLogger()
    if getattr(root, "codesharp_component", None) == component and stream is None:
        return
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonLines(component) if os.environ.get(FORMAT_ENV, "text") == "json" else Text(component))
    root.handlers = [handler]
    root.setLevel(logging.WARNING)  # other libraries (HTTP clients, migrations, XLA): warnings only
    logging.getLogger("codesharp").setLevel(os.environ.get(LEVEL_ENV, default_level).upper())
    root.codesharp_component = component


def logger(component: str) -> logging.Logger:
    return logging.getLogger(f"codesharp.{component}")
