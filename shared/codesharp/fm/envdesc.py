"""The environment description every role reads: the installed Craftax source with every
reward and achievement reference removed (statement by statement, on the syntax tree),
followed by our Craftax guide, or another tutorial file."""

import ast
import copy
import functools
import importlib.util
import os
import re

SOURCES = ("craftax.craftax.craftax_state", "craftax.craftax.constants", "craftax.craftax.game_logic")
GUIDE = os.path.join(os.path.dirname(__file__), "guide.md")
_HIDDEN = re.compile(r"achievement|reward", re.I)
_BODIES = ("body", "orelse", "finalbody", "handlers")


def _mentions_hidden(node: ast.AST) -> bool:
    return bool(_HIDDEN.search(ast.unparse(node)))


def _header(node: ast.stmt) -> ast.stmt:
    shell = copy.copy(node)
    for name in _BODIES:
        if isinstance(getattr(shell, name, None), list):
            setattr(shell, name, [ast.Pass()] if name == "body" else [])
    return shell


def scrub(statements: list[ast.stmt]) -> list[ast.stmt]:
    """``statements`` without any that mention rewards or achievements; compound
    statements keep their clean parts."""
    kept = []
    for node in statements:
        if any(isinstance(getattr(node, name, None), list) for name in _BODIES):
            if _mentions_hidden(_header(node)):
                continue
            for name in _BODIES:
                body = getattr(node, name, None)
                if isinstance(body, list) and body:
                    setattr(node, name, scrub(body) if name != "handlers" else body)
            kept.append(node)
        elif not _mentions_hidden(node):
            kept.append(node)
    return kept or [ast.Pass()]


def scrubbed_source(module: str) -> str:
    """The source of Craftax's ``module`` with its scoring code removed (what the FMs read
    of the environment)."""
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin:
        raise ValueError(f"cannot find the source of {module}; is craftax installed?")
    with open(spec.origin, encoding="utf-8") as handle:
        tree = ast.parse(handle.read())
    tree.body = scrub(tree.body)
    return ast.unparse(tree)


@functools.cache
def environment_description(tutorial_path: str | None = None, modules: tuple[str, ...] = SOURCES) -> str:
    """Source code of ``modules`` (scrubbed) and the guide (or ``tutorial_path``)."""
    parts = [f"# ---- {module} (scoring code removed)\n{scrubbed_source(module)}" for module in modules]
    with open(tutorial_path or GUIDE, encoding="utf-8") as handle:
        parts.append(handle.read())
    return "\n\n".join(parts)
