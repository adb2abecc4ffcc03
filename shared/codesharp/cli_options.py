"""Options that several ``codesharp`` commands share, described one way."""

import argparse

from codesharp.config import PRESETS

JSON_HELP = "print JSON instead of tables and progress bars: event lines, and the result as the last line"


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


def add_preset_option(
    parser: argparse.ArgumentParser,
    default: str | None = "demo",
    help: str = "configuration preset: paper (Tables 6-8) or demo (laptop scale)",
) -> None:
    parser.add_argument("--preset", choices=tuple(PRESETS), default=default, help=help)
