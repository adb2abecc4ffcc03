"""What a skill's code says, read from its syntax tree: the success condition assigned in
``_finalize`` and the condition of each entry of ``cond_fns``, in order. The archive stores
these (with the prerequisites the sandbox traced), so what later prompts, the skill graph
and C(σ) are told is the code that runs, not the proposal it came from."""

import ast
import textwrap
from dataclasses import dataclass


@dataclass(frozen=True)
class CodeFacts:
    """``success``: the success expression; ``conditions``: one expression per condition
    function (None where the code computes it in a way that has no single expression)."""

    success: str | None
    conditions: tuple[str | None, ...]


def _methods(tree: ast.Module) -> tuple[dict[str, ast.FunctionDef], ast.FunctionDef | None]:
    methods = {
        node.name: node
        for cls in tree.body
        if isinstance(cls, ast.ClassDef)
        for node in cls.body
        if isinstance(node, ast.FunctionDef)
    }
    return methods, methods.get("__init__")


def _single_return(method: ast.FunctionDef) -> ast.expr | None:
    returns = [n.value for n in ast.walk(method) if isinstance(n, ast.Return) and n.value is not None]
    return returns[0] if len(returns) == 1 else None


def _self_call(value: ast.expr, methods: dict[str, ast.FunctionDef]) -> ast.FunctionDef | None:
    """The method ``value`` calls when it is ``self._name(...)``."""
    if (
        isinstance(value, ast.Call)
        and isinstance(value.func, ast.Attribute)
        and isinstance(value.func.value, ast.Name)
        and value.func.value.id == "self"
    ):
        return methods.get(value.func.attr)
    return None


def _inlined(value: ast.expr, methods: dict[str, ast.FunctionDef]) -> str | None:
    """``value`` as source, with one level of ``self._helper(...)`` replaced by the helper's
    single returned expression."""
    helper = _self_call(value, methods)
    if helper is not None:
        value = _single_return(helper)
    return ast.unparse(value) if value is not None else None


def success_expression(code: str) -> str | None:
    """The expression assigned to ``success`` in ``_finalize`` (one level of helper methods
    inlined), or None when the code does not say."""
    tree = _parse(code)
    if tree is None:
        return None
    methods, _ = _methods(tree)
    finalize = methods.get("_finalize")
    if finalize is None:
        return None
    assigned = [
        node.value
        for node in ast.walk(finalize)
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "success" for t in node.targets)
    ]
    return _inlined(assigned[0], methods) if len(assigned) == 1 else None


def condition_expressions(code: str) -> tuple[str | None, ...] | None:
    """The condition of each entry of ``self.cond_fns`` in ``__init__``, in order, or None
    when the code has no literal tuple of them."""
    tree = _parse(code)
    if tree is None:
        return None
    methods, init = _methods(tree)
    if init is None:
        return None
    for node in ast.walk(init):
        if (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Attribute)
            and node.targets[0].attr == "cond_fns"
            and isinstance(node.value, ast.Tuple | ast.List)
        ):
            return tuple(_inlined(fn.body, methods) if isinstance(fn, ast.Lambda) else None for fn in node.value.elts)
    return None


def code_facts(code: str) -> CodeFacts:
    """The success expression and the condition expressions read from a skill's ``code``
    without running it."""
    return CodeFacts(success_expression(code), condition_expressions(code) or ())


def _parse(code: str) -> ast.Module | None:
    try:
        return ast.parse(textwrap.dedent(code))
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return None
