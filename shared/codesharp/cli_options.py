"""Options that several ``codesharp`` commands share, described one way."""

import argparse
import os

from codesharp.config import PRESETS

JSON_HELP = "print JSON instead of tables and progress bars: event lines, and the result as the last line"


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


def add_preset_option(
    parser: argparse.ArgumentParser,
    default: str | None = "demo",
    help: str = "configuration preset: paper (Tables 6-8) or demo (laptop scale)",
) -> None:
    """``--preset`` (paper or demo) on ``parser``, with ``default`` and ``help`` for
    commands that read it differently."""
    parser.add_argument("--preset", choices=tuple(PRESETS), default=default, help=help)


def add_fm_options(parser, default: str | None) -> None:
    """``--fm``, ``--fm-base-url`` and ``--fm-model`` (``default`` None: the run's own;
    otherwise ``CODESHARP_FM``, ``CODESHARP_FM_BASE_URL`` and ``CODESHARP_FM_MODEL`` set
    the defaults, as the compose file does)."""
    env = (lambda name: os.environ.get(name) or None) if default is not None else (lambda name: None)
    default = env("CODESHARP_FM") or default
    shown = default or "the run's"
    parser.add_argument(
        "--fm", choices=("offline", "openai"), default=default, help=f"FM backend (default: {shown}; CODESHARP_FM)"
    )
    parser.add_argument(
        "--fm-base-url",
        default=env("CODESHARP_FM_BASE_URL"),
        help="OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1 (CODESHARP_FM_BASE_URL)",
    )
    parser.add_argument(
        "--fm-model", default=env("CODESHARP_FM_MODEL"), help="model name on that server (CODESHARP_FM_MODEL)"
    )
