"""``codesharp fm parse``: parse one saved FM answer the way the loop would."""

import argparse
import json
import sys

from codesharp.cli_options import add_json_option
from codesharp.fm import parsers
from codesharp.fm.parsers import ParseError
from codesharp.schemas.fm import ROLES


def register(subparsers) -> None:
    fm = subparsers.add_parser("fm", help="foundation-model roles: parse answers")
    commands = fm.add_subparsers(dest="fm_command", metavar="ACTION")
    commands.required = True
    parse = commands.add_parser("parse", help="parse a saved answer of one role; exit 1 when it is unusable")
    parse.add_argument("--role", required=True, choices=ROLES, help="the role whose answer the file holds")
    parse.add_argument("file", help="the answer text ('-' reads stdin)")
    parse.add_argument("--skills", help="comma-separated archive skill names: check prerequisites against them")
    parse.add_argument("--parent-success", help="mutator: the parent's success condition, which must not change")
    add_json_option(parse)
    parse.set_defaults(func=parse_command)


def parse_answer(role: str, text: str, known: list[str] | None = None, parent_success: str | None = None):
    """``role``'s parser on ``text`` (the proposer's: ``known`` prerequisite names; the
    mutator's: also the ``parent_success`` it must keep); the parsed answer, or a ParseError."""

    if role == "proposer":
        return parsers.parse_proposals(text, known)
    if role == "implementor":
        return parsers.parse_implementation(text)
    if role == "judge":
        return parsers.parse_judge(text)
    if role == "mutator":
        return parsers.parse_mutation(text, known, parent_success)
    return parsers.parse_plan(text)


def parse_command(args: argparse.Namespace) -> int:

    try:
        text = sys.stdin.read() if args.file == "-" else open(args.file, encoding="utf-8", errors="replace").read()
    except OSError as error:
        print(f"cannot read {args.file}: {error}", file=sys.stderr)
        return 2
    known = [s.strip() for s in args.skills.split(",") if s.strip()] if args.skills else None
    try:
        parsed = parse_answer(args.role, text, known, args.parent_success)
    except ParseError as error:
        print(f"cannot parse the {args.role} answer: {error}", file=sys.stderr)
        if args.json:
            print(json.dumps({"ok": False, "error": str(error)}))
        return 1
    print(parsed.model_dump_json() if args.json else parsed.model_dump_json(indent=2))
    return 0
