"""Parsers for every FM role's answer: tolerant of form, strict about meaning.

Form: reasoning before the answer (``<think>`` blocks, or a dangling ``</think>``), markdown
fences, text around the markers, a missing end marker, markers in either order and misspelt
(``</proposal_start>``, ``</start_proposal>``, ``<proposal-start>``, ``[proposals start]``)
or left out (the fields, or a JSON object, fenced or not, with or without a language tag),
keys quoted, bold or snake_case, code as a string holding a Markdown fence or triple-quoted
around docstrings, Python-style dicts with single quotes, ``True``/``true``, comments and
trailing commas, and the judge's plain refusal. The answer corpus in ``tests/fm_corpus``
holds each of these styles.

Meaning: a proposal needs a name, a known category and a success condition, and every
prerequisite must be a skill of the archive when the archive is given; an implementation
needs non-empty code that defines a class; a mutation must keep the parent's success
condition exactly (compared as Python syntax trees, so spacing and redundant parentheses
do not matter). Anything else raises :class:`ParseError` with the reason, for the caller
to record as a failure.
"""

import ast
import functools
import io
import json
import math
import re
import textwrap
import tokenize
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from codesharp.schemas.fm import (
    CATEGORIES,
    ConditionParsed,
    ImplementationParsed,
    JudgeAnswer,
    MutationParsed,
    PlanParsed,
    ProposalParsed,
    ProposerAnswer,
    Selection,
)
from codesharp.sharp.code_facts import success_expression
from codesharp.sharp.policy import MAX_REWARD

NO_CONDITION = re.compile(r"no implementation (for a condition )?(is )?needed|^\s*(none|n/?a|-)?\s*$", re.I)
REFUSAL = re.compile(
    r"did not pass (the )?judge?ment|reject(ed)? (all|every)|no (skill|proposal)s? (is |are )?selected", re.I
)
_CATEGORY_ALIASES = {
    "navigation": "Navigation",
    "survival": "Survival",
    "resourcegathering": "Resource Gathering",
    "gatheringresources": "Resource Gathering",
    "gathering": "Resource Gathering",
    "resources": "Resource Gathering",
    "crafting": "Crafting",
    "fighting": "Fighting",
    "fightingmobs": "Fighting",
    "combat": "Fighting",
}


T = TypeVar("T")


class ParseError(ValueError):
    """An FM answer that cannot be used; the message says why."""


def _answer_parser(parse: Callable[..., T]) -> Callable[..., T]:
    """``parse``, with any failure on an answer raised as :class:`ParseError`: a deeply
    nested literal (RecursionError), an absurd number (ValueError), memory, anything else
    becomes an unusable answer, never a crash of the caller."""

    @functools.wraps(parse)
    def guarded(*args: Any, **kwargs: Any) -> T:
        try:
            return parse(*args, **kwargs)
        except ParseError:
            raise
        except (Exception, RecursionError, MemoryError) as error:  # noqa: BLE001 - the answer is untrusted text
            raise ParseError(
                f"the answer could not be read: {type(error).__name__}: {_clip(str(error), 200)}"
            ) from None

    return guarded


# ---------------------------------------------------------------------------- form


def split_reasoning(text: str) -> tuple[str, str]:
    """(answer, reasoning): ``<think>`` blocks and anything before a dangling ``</think>``
    are reasoning."""
    reasoning = []

    def keep(match: re.Match) -> str:
        reasoning.append(match.group(1).strip())
        return ""

    answer = re.sub(r"<think>(.*?)</think>", keep, text, flags=re.S | re.I)
    if re.search(r"</think>", answer, re.I):
        before, answer = re.split(r"</think>", answer, maxsplit=1, flags=re.I)
        reasoning.insert(0, before.strip())
    answer = re.sub(r"<think>.*\Z", "", answer, flags=re.S | re.I)  # reasoning that never ended
    return answer.strip(), "\n\n".join(r for r in reasoning if r)


def _marker(family: str, edge: str) -> re.Pattern:
    """``</family_edge>`` as models write it: ``<`` or ``[``, with or without the slash,
    ``family_edge`` or ``edge_family``, joined by ``_``, ``-`` or spaces, a plural family."""
    name = rf"(?:{family}s?[\s_-]*{edge}|{edge}[\s_-]*{family}s?)"
    return re.compile(rf"[<\[]\s*/?\s*{name}\s*/?\s*[>\]]", re.I)


def blocks(text: str, family: str) -> list[str]:
    """The texts between ``</family_start>`` (or ``</start_family>``, and misspellings of
    them: :func:`_marker`) markers and their end markers; a missing end marker runs to the
    next start or the end of the text."""
    start, end = _marker(family, "start"), _marker(family, "end")
    starts = list(start.finditer(text))
    found = []
    for i, match in enumerate(starts):
        stop = starts[i + 1].start() if i + 1 < len(starts) else len(text)
        body = text[match.end() : stop]
        closing = end.search(body)
        found.append(body[: closing.start()] if closing else body)
    return found


def tolerant_literal(text: str) -> Any:
    """JSON, or a Python literal with comments, ``true``/``false``/``null`` and trailing commas."""
    text = _strip_fences(text)
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        pass
    try:
        tokens = []
        for token in tokenize.generate_tokens(io.StringIO(text).readline):
            if token.type == tokenize.COMMENT:
                continue
            if token.type == tokenize.NAME and token.string in ("true", "false", "null"):
                token = token._replace(string={"true": "True", "false": "False", "null": "None"}[token.string])
            tokens.append((token.type, token.string))
        return ast.literal_eval(tokenize.untokenize(tokens).strip())
    except (tokenize.TokenError, SyntaxError, ValueError, IndentationError, MemoryError, RecursionError) as error:
        raise ParseError(f"not a readable literal ({type(error).__name__}): {_clip(text, 120)}") from None


def _strip_fences(text: str) -> str:
    text = text.strip()
    fenced = re.fullmatch(r"```[\w+-]*\s*\n?(.*?)\n?```", text, re.S)
    return fenced.group(1).strip() if fenced else text


def _clip(text: str, limit: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _key_pattern(keys: Iterable[str]) -> re.Pattern:
    """A key as JSON, Python or Markdown writes it: quoted or bold, spaced or snake_case."""
    names = "|".join(re.escape(k).replace(r"\ ", r"[\s_]*") for k in keys)
    return re.compile(rf"[\"'*]*\b(?:{names})\b[\"'*]*\s*:\s*", re.I)


def _find(block: str, keys: Iterable[str]) -> int | None:
    match = _key_pattern(keys).search(block)
    return match.end() if match else None


def _string_end(text: str, start: int) -> int:
    quote, i = text[start], start + 1
    while i < len(text):
        if text[i] == "\\":
            i += 2
            continue
        if text[i] == quote:
            return i + 1
        i += 1
    return len(text)


def _bracket_end(text: str, start: int) -> int:
    pairs, stack, i = {"{": "}", "[": "]", "(": ")"}, [], start
    while i < len(text):
        char = text[i]
        if char in "\"'":
            i = _string_end(text, i)
            continue
        if char == "#":
            newline = text.find("\n", i)
            i = len(text) if newline < 0 else newline
            continue
        if char in pairs:
            stack.append(pairs[char])
        elif stack and char == stack[-1]:
            stack.pop()
            if not stack:
                return i + 1
        i += 1
    return len(text)


def _decode_string(literal: str) -> str:
    try:
        value = ast.literal_eval(literal)
        if isinstance(value, str):
            return value
    except (SyntaxError, ValueError):
        pass
    body = literal[1:-1] if len(literal) >= 2 and literal[-1] == literal[0] else literal[1:]
    return body.replace('\\"', '"').replace("\\'", "'").replace("\\n", "\n").replace("\\t", "\t")


def read_value(block: str, position: int) -> Any:
    """The value that starts at ``position``: a fenced block, a (triple-)quoted string, a
    dict or list, or a bare token up to the end of the line."""
    rest = block[position:].lstrip()
    if not rest:
        return ""
    if rest.startswith("```"):
        close = rest.find("```", 3)
        return _strip_fences(rest[: close + 3] if close > 0 else rest + "\n```")
    for triple in ('"""', "'''"):
        if rest.startswith(triple):
            close = rest.find(triple, 3)
            return rest[3 : close if close > 0 else len(rest)]
    if rest[0] in "\"'":
        return _decode_string(rest[: _string_end(rest, 0)])
    if rest[0] in "{[":
        return tolerant_literal(rest[: _bracket_end(rest, 0)])
    token = re.match(r"[^,\n}]*", rest).group(0).strip()
    try:
        return ast.literal_eval(token)
    except (SyntaxError, ValueError):
        return token


def field(block: str, *keys: str, default: Any = None) -> Any:
    position = _find(block, keys)
    return default if position is None else read_value(block, position)


def code_field(block: str, *keys: str) -> str:
    """Code after ``keys``: fenced, triple-quoted, a JSON string with ``\\n`` escapes, or
    raw lines up to the end of the block."""
    position = _find(block, keys)
    if position is None:
        fenced = re.search(r"```(?:python|py)?\s*\n(.*?class\s+\w+.*?)```", block, re.S)
        return textwrap.dedent(fenced.group(1)) if fenced else ""
    rest = block[position:].strip()
    if rest.startswith(('"""', "'''")):  # up to the last triple quote: the class may hold docstrings
        close = rest.rfind(rest[:3], 3)
        return textwrap.dedent(_strip_fences(rest[3 : close if close > 0 else len(rest)])).strip("\n") + "\n"
    if rest.startswith("```"):
        return textwrap.dedent(str(read_value(rest, 0))).strip("\n") + "\n"
    if rest[:1] in "\"'":
        literal = rest[: _string_end(rest, 0)]
        decoded = _decode_string(literal)
        if "class " in decoded and literal.endswith(rest[0]) and len(literal) > 2:
            return textwrap.dedent(_strip_fences(decoded)).strip("\n") + "\n"
        rest = rest[1:]
    rest = re.sub(r"[\"']?\s*[,}]?\s*\Z", "", rest.rstrip())
    if "\n" not in rest and "\\n" in rest:
        rest = _decode_string('"' + rest + '"')
    return textwrap.dedent(_strip_fences(rest)).strip("\n") + "\n"


# ---------------------------------------------------------------------------- meaning


def skill_name(value: Any, what: str = "skill name") -> str:
    """A CamelCase identifier: spaces, underscores and punctuation are dropped."""
    name = re.sub(r"[^0-9A-Za-z]", "", str(value or ""))
    if not name or not name[0].isalpha() or len(name) > 80:
        raise ParseError(f"the {what} {value!r} is not a usable name (letters and digits, starting with a letter)")
    return name


def category(value: Any) -> str:
    key = re.sub(r"[^a-z]", "", str(value or "").lower())
    if key in _CATEGORY_ALIASES:
        return _CATEGORY_ALIASES[key]
    raise ParseError(f"unknown skill category {value!r}; use one of {', '.join(CATEGORIES)}")


def _number(value: Any, what: str, default: float | None = None) -> float:
    if value in (None, "") and default is not None:
        return default
    match = re.search(r"-?\d+(\.\d+)?([eE][-+]?\d+)?", _clip(str(value), 200))
    number = float(match.group(0)) if match else math.nan
    if not math.isfinite(number):
        raise ParseError(f"{what} must be a number, got {value!r}")
    return number


def _assigned_reward(value: Any) -> float:
    reward = _number(value, "the assigned reward", default=1.0)
    if not 0 < reward <= MAX_REWARD:
        raise ParseError(f"the assigned reward must be in (0, {MAX_REWARD:g}], got {reward:g}")
    return reward


def _index(value: Any) -> int | None:
    """The first integer in ``value``, if it has at most 9 digits (a longer one is no index)."""
    match = re.search(r"\d+", _clip(str(value if value is not None else ""), 200))
    if not match:
        return None
    if len(match.group(0)) > 9:
        raise ParseError(f"{match.group(0)[:20]}... is not a skill index")
    return int(match.group(0))


def conditions(value: Any, known: Iterable[str] | None) -> list[ConditionParsed]:
    """Starting conditions as ``{"Condition 1": [condition, skill], ...}``, a list of such
    pairs, or dicts with condition/prerequisite keys; placeholders mean none."""
    if value in (None, "") or (isinstance(value, str) and NO_CONDITION.search(value)):
        return []
    items = list(value.values()) if isinstance(value, dict) else value
    if not isinstance(items, list):
        raise ParseError(
            f"starting conditions must be a dict or list of [condition, skill] pairs, got {_clip(str(value), 80)}"
        )
    known_names = set(known) if known is not None else None
    parsed = []
    for item in items:
        if isinstance(item, dict):
            text = item.get("condition") or item.get("Condition") or ""
            skill = item.get("prerequisite") or item.get("skill") or item.get("Prerequisite") or ""
        elif isinstance(item, list | tuple) and len(item) == 2:
            text, skill = item
        else:
            raise ParseError(f"a starting condition must pair a condition with a skill, got {_clip(str(item), 80)}")
        if NO_CONDITION.search(str(text)) or NO_CONDITION.search(str(skill)):
            continue
        name = skill_name(skill, "prerequisite skill")
        if known_names is not None and name not in known_names:
            raise ParseError(f"unknown prerequisite {name!r}: it is not in the archive")
        parsed.append(ConditionParsed(condition=str(text).strip(), prerequisite=name))
    return parsed


def _required(value: Any, what: str) -> str:
    text = str(value or "").strip()
    if not text:
        raise ParseError(f"the answer has no {what}")
    return text


def _answer_blocks(text: str, family: str, what: str, key: str) -> list[str]:
    """The marked blocks of the answer; without markers, the answer itself when it holds
    ``key`` (a model that left the markers out and wrote the fields, plain or as JSON)."""
    answer, _ = split_reasoning(text)
    found = blocks(answer, family)
    if found:
        return found
    if _find(answer, [key]) is not None:
        return [answer]
    raise ParseError(
        f'no {what} in the answer: neither </{family}_start> ... </{family}_end> markers nor a "{key}" field'
    )


# ---------------------------------------------------------------------------- roles


def parse_proposal_block(block: str, known: Iterable[str] | None = None) -> ProposalParsed:
    """One proposed skill from the text of its block.

    Args:
        block: the lines of one proposal ("Skill Name: ...", "Success Condition: ...", ...).
        known: skill names a condition's prerequisite may name (None: any).

    Returns:
        The parsed proposal; a ParseError says which field is missing or malformed.
    """
    return ProposalParsed(
        name=skill_name(field(block, "Skill Name", "Name")),
        category=category(field(block, "Skill Type", "Skill Category", "Category")),
        description=str(field(block, "Skill Description", "Description", default="")).strip(),
        reward=_assigned_reward(field(block, "Assigned Reward", "Reward")),
        success_condition=_required(field(block, "Success Condition"), "success condition"),
        conditions=conditions(field(block, "Starting Conditions", "Start Conditions", "Conditions"), known),
    )


@_answer_parser
def parse_proposals(text: str, known: Iterable[str] | None = None) -> ProposerAnswer:
    """Every proposal block of a proposer answer; raises when none is usable."""
    known = list(known) if known is not None else None
    proposals, errors = [], []
    for block in _answer_blocks(text, "proposal", "skill proposal", "Skill Name"):
        try:
            proposals.append(parse_proposal_block(block, known))
        except ParseError as error:
            errors.append(str(error))
    if not proposals:
        raise ParseError("; ".join(errors))
    return ProposerAnswer(proposals=proposals)


def _implementation_block(text: str) -> str:
    answer, _ = split_reasoning(text)
    found = blocks(answer, "proposal")
    return found[-1] if found else answer


@_answer_parser
def parse_implementation(text: str) -> ImplementationParsed:
    """The implementor's answer: the skill class with its name, index and description.

    Returns:
        The parsed implementation (the code unchecked: the sandbox checks it); a ParseError
        when the answer holds no skill code or no class.
    """
    block = _implementation_block(text)
    code = code_field(block, "Skill Function", "Skill Code", "Code")
    if not code.strip():
        raise ParseError('the answer has no skill code (expected "Skill Function" with the class)')
    classes = re.findall(r"^\s*class\s+([A-Za-z_]\w*)", code, re.M)
    if not classes:
        raise ParseError("the skill code defines no class; write the skill class of the template")
    name = field(block, "Skill Name", "Name") or classes[0]
    return ImplementationParsed(
        name=skill_name(name),
        index=_index(field(block, "Skill Index", "Index")),
        description=str(field(block, "Skill Description", "Description", default="")).strip(),
        code=code,
    )


@_answer_parser
def parse_judge(text: str, candidates: list[str] | None = None) -> JudgeAnswer:
    """The judge's picks (at most two). ``candidates``: proposal names by index, to check
    the indices and mend an index that disagrees with the name."""
    answer, _ = split_reasoning(text)
    answer, rejected = _rejections(answer, candidates)
    found = blocks(answer, "decision") or _bare_decisions(answer)
    if not found:
        if REFUSAL.search(answer):
            return JudgeAnswer(selected=[], rejected=rejected)
        raise ParseError("no decision between </decision_start> and </decision_end>, and no refusal")
    value = tolerant_literal(found[-1])
    items = value if isinstance(value, list) else [value]
    selected = []
    for item in items:
        if not isinstance(item, dict):
            raise ParseError(
                f"each decision must be a dict with the skill name and proposal index, got {_clip(str(item), 80)}"
            )
        name = skill_name(item.get("Skill Names") or item.get("Skill Name") or item.get("name"))
        index = _index(item.get("Proposal Index", item.get("proposal_index", item.get("index"))))
        if candidates is not None:
            if name in candidates and (index is None or index >= len(candidates) or candidates[index] != name):
                index = candidates.index(name)
            if index is None or not 0 <= index < len(candidates):
                raise ParseError(f"the judge picked proposal {index} ({name}), which does not exist")
        elif index is None:
            raise ParseError(f"the judge's pick {name!r} has no proposal index")
        reason = str(item.get("Decision Reason") or item.get("reason") or "").strip()
        selected.append(Selection(name=name, proposal_index=index, reason=reason))
    if len(selected) > 2:
        raise ParseError(f"the judge picked {len(selected)} proposals; at most 2 are allowed")
    return JudgeAnswer(
        selected=selected, rejected={k: v for k, v in rejected.items() if k not in {s.proposal_index for s in selected}}
    )


def _rejections(answer: str, candidates: list[str] | None) -> tuple[str, dict[int, str]]:
    """The answer without its optional ``</rejections_start>`` block, and the reasons that
    block gives by proposal index. Never an error: a malformed block only loses its reasons."""
    bodies = blocks(answer, "rejection")
    reasons: dict[int, str] = {}
    for body in bodies:
        answer = answer.replace(body, "")
        try:
            value = tolerant_literal(body)
        except ParseError:
            continue
        for item in value if isinstance(value, list) else [value]:
            if not isinstance(item, dict):
                continue
            name = str(item.get("Skill Names") or item.get("Skill Name") or item.get("name") or "")
            try:
                index = _index(item.get("Proposal Index", item.get("proposal_index", item.get("index"))))
            except ParseError:
                continue
            if candidates is not None and name in candidates:
                index = candidates.index(name)
            reason = str(item.get("Decision Reason") or item.get("reason") or "").strip()
            if index is not None and reason and (candidates is None or 0 <= index < len(candidates)):
                reasons[index] = reason
    for edge in ("start", "end"):
        answer = _marker("rejection", edge).sub("", answer)
    return answer, reasons


def _bare_decisions(answer: str) -> list[str]:
    """The judge's list or dict of picks written without the markers (fenced or not)."""
    position = _find(answer, ["Skill Names", "Skill Name"])
    if position is None:
        return []
    opening = max(answer.rfind("[", 0, position), answer.rfind("{", 0, position))
    return [answer[opening : _bracket_end(answer, opening)]] if opening >= 0 else []


def same_expression(a: str, b: str) -> bool:
    """True when two Python expressions have the same syntax tree."""
    try:
        return ast.dump(ast.parse(a.strip(), mode="eval")) == ast.dump(ast.parse(b.strip(), mode="eval"))
    except SyntaxError:
        return " ".join(a.split()) == " ".join(b.split())


@_answer_parser
def parse_mutation(text: str, known: Iterable[str] | None = None, parent_success: str | None = None) -> MutationParsed:
    """The mutator's answer: the refined skill's code and what the mutation changes.

    Args:
        text: the FM's answer.
        known: skill names a condition's prerequisite may name (None: any).
        parent_success: the refined skill's success condition, which a mutation must keep
            (None: not checked).

    Returns:
        The parsed mutation; a ParseError when a field is missing or the success condition
        changed.
    """
    block = _answer_blocks(text, "mutation", "mutation", "Mutation Name")[-1]
    success = _required(field(block, "Success Condition"), "success condition")
    if parent_success is not None and not same_expression(success, parent_success):
        raise ParseError(f"the mutation changes the success condition to {success!r}; it must stay {parent_success!r}")
    return MutationParsed(
        name=skill_name(field(block, "Skill Name")),
        mutation_name=skill_name(field(block, "Mutation Name"), "mutation name"),
        index=_index(field(block, "Skill Index")),
        mutation_index=_index(field(block, "Mutation Index")),
        description=str(field(block, "Skill Description", default="")).strip(),
        mutation_description=str(field(block, "Mutation Description", default="")).strip(),
        success_condition=success,
        reward=_assigned_reward(field(block, "Assigned Reward", "Reward")),
        conditions=conditions(field(block, "Mutation Starting Conditions", "Starting Conditions"), known),
    )


@_answer_parser
def parse_plan(text: str) -> PlanParsed:
    """The policy planner's answer: a ``BenchmarkSolver`` class, parsed like an implementation.

    Returns:
        Its name, description and code (checked by the sandbox, not here).
    """
    implementation = parse_implementation(text)
    return PlanParsed(name=implementation.name, description=implementation.description, code=implementation.code)


@_answer_parser
def check_success_kept(code: str, parent_success: str) -> None:
    """Raise unless ``code``'s ``_finalize`` keeps ``parent_success`` (mutations must)."""
    found = success_expression(code)
    if found is None or not same_expression(found, parent_success):
        raise ParseError(
            f"the mutated code's success condition is {found!r}; it must be exactly the parent's {parent_success!r}"
        )
