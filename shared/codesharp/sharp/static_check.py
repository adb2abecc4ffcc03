"""Static validation of FM-written skill code, before any of it runs.

The code is parsed with :mod:`ast` and every node is checked against an allow-list (node
types, names, attribute names, imports) derived from :mod:`codesharp.sharp.policy`.
Anything outside it is rejected with a message the implementor FM can act on, naming the
line. The rules, in short:

- size limits on the source, the node count and the nesting depth;
- top level: imports of the allowed modules only, one class, docstrings;
- class body: methods (no decorators; no dunder names but ``__init__``), docstrings and
  constant assignments; nothing else runs at class-definition time;
- no dunder names or attributes anywhere, no non-ASCII identifiers (look-alikes);
- names: only the facade's names, safe builtins, and names the code binds itself; the
  class's own name is never read (it would let a method bind ``self`` to anything);
  ``self`` is bound only as the first parameter of a method;
- attributes: on ``self`` any non-dunder name; elsewhere only the state fields, array
  methods, facade members and enum members of the policy (no ``format``, ``tofile``,
  ``gi_frame``, ``f_globals``, ...);
- no state between calls: only ``self.x`` may be assigned, and only in ``__init__``; what
  it is assigned may not be a list, a comprehension, a generator or an iterator (``list``,
  ``zip``, ``enumerate``); what a call returns is checked once the skill exists
  (:func:`codesharp.sharp.skill.kept_state`);
- imports only at the top of the module (an import anywhere else is rejected);
- strings only as docstrings or literal arguments of calls: no string operations,
  formatting, comparisons, string defaults or string constants;
- annotations only of names, attributes and subscripts of them (``Tuple[int, Any]``):
  nothing that computes (they are evaluated when the class is defined);
- no ``while``, ``try``, ``with``, ``global``, ``del``, ``yield``, ``async``, f-strings,
  decorators, star-imports, ``**`` unpacking, bytes literals or subscript assignment.
"""

import ast
import hashlib
import textwrap
from dataclasses import dataclass

from codesharp.sharp import policy

MAX_SOURCE_BYTES = 64 * 1024
MAX_NODES = 20_000
MAX_DEPTH = 64
MAX_STRING = 2_000


class StaticRejection(ValueError):
    """Code the static checker rejects. ``stage`` is ``parse`` or ``static``."""

    def __init__(self, stage: str, message: str, line: int | None = None):
        self.stage = stage
        self.line = line
        super().__init__(f"line {line}: {message}" if line else message)


@dataclass(frozen=True)
class ValidatedSource:
    """Skill source that passed the static check: its normalised text, that text's hash and
    the skill class it defines."""

    source: str  # normalised: dedented, LF line ends, no trailing spaces, one final newline
    content_hash: str  # sha256 of ``source``
    class_name: str


def normalise_source(code: str) -> str:
    """The canonical text of ``code``: what is hashed, checked, stored and run."""
    text = code.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
    lines = [line.rstrip() for line in textwrap.dedent(text).split("\n")]
    return "\n".join(lines).strip("\n") + "\n"


def source_hash(source: str) -> str:
    """The sha256 hex digest of ``source`` (its UTF-8 bytes)."""
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


_EXPRESSIONS = (
    ast.BoolOp,
    ast.BinOp,
    ast.UnaryOp,
    ast.Lambda,
    ast.IfExp,
    ast.Compare,
    ast.Call,
    ast.Constant,
    ast.Attribute,
    ast.Subscript,
    ast.Starred,
    ast.Name,
    ast.List,
    ast.Tuple,
    ast.Slice,
    ast.ListComp,
    ast.GeneratorExp,
    ast.comprehension,
    ast.keyword,
    ast.arguments,
    ast.arg,
)
_STATEMENTS = (ast.Return, ast.Assign, ast.AugAssign, ast.AnnAssign, ast.If, ast.For, ast.Expr, ast.Pass)
_OPERATORS = (
    ast.expr_context,
    ast.boolop,
    ast.operator,
    ast.unaryop,
    ast.cmpop,
)
_ALLOWED_NODES = (
    _EXPRESSIONS
    + _STATEMENTS
    + _OPERATORS
    + (ast.Module, ast.ClassDef, ast.FunctionDef, ast.Import, ast.ImportFrom, ast.alias)
)

_NODE_ADVICE = {
    ast.While: "loops without a fixed bound are not allowed; a condition judges one transition",
    ast.Try: "exception handling is not allowed; write conditions that cannot fail",
    ast.With: "context managers are not allowed",
    ast.JoinedStr: "f-strings are not allowed; skills need no text",
    ast.Dict: "dict literals are not needed in a skill; use tuples",
    ast.Global: "global and nonlocal are not allowed",
    ast.Nonlocal: "global and nonlocal are not allowed",
    ast.Delete: "del is not allowed",
    ast.Raise: "raise is not allowed; return a boolean instead",
    ast.AsyncFunctionDef: "async code is not allowed",
    ast.Yield: "generators are not allowed",
    ast.YieldFrom: "generators are not allowed",
    ast.Await: "async code is not allowed",
    ast.NamedExpr: "assignment expressions (:=) are not allowed",
    ast.Assert: "assert is not allowed; return a boolean instead",
}


def _reject(message: str, node: ast.AST | None = None) -> StaticRejection:
    return StaticRejection("static", message, getattr(node, "lineno", None))


def _parse(source: str) -> ast.Module:
    if len(source.encode("utf-8")) > MAX_SOURCE_BYTES:
        raise StaticRejection("parse", f"the code is longer than {MAX_SOURCE_BYTES} bytes; write a shorter skill")
    try:
        return ast.parse(source, "<skill>")
    except SyntaxError as error:
        raise StaticRejection("parse", f"syntax error: {error.msg}", error.lineno) from None
    except (ValueError, RecursionError, MemoryError) as error:
        raise StaticRejection("parse", f"the code cannot be parsed: {type(error).__name__}: {error}") from None


def _check_size(tree: ast.Module) -> None:
    count, stack = 0, [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise _reject(f"the code has more than {MAX_NODES} syntax nodes; write a smaller skill")
        if depth > MAX_DEPTH:
            raise _reject(f"expressions are nested more than {MAX_DEPTH} deep; split them into helper methods", node)
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))


def _is_dunder(name: str) -> bool:
    return name.startswith("__") or name.endswith("__")


def _check_identifier(name: str, node: ast.AST, what: str) -> None:
    if not name.isascii():
        raise _reject(f"{what} {name!r} uses non-ASCII characters; use plain ASCII identifiers", node)
    if _is_dunder(name) and not (what == "method" and name == "__init__"):
        raise _reject(f"{what} {name!r}: double-underscore names are not allowed", node)


class _Checker:
    def __init__(self, class_name: str):
        self.class_name = class_name
        self.globals = policy.global_names()
        self.attributes = policy.allowed_attributes()
        self.bound: set[str] = set()
        self.methods: set[ast.FunctionDef] = set()
        self.method: str | None = None  # the method being walked
        self.string_ok: set[int] = set()  # ids of string constants in an allowed place

    # -- structure ----------------------------------------------------------------------
    def check_module(self, tree: ast.Module) -> None:
        for node in tree.body:
            if isinstance(node, ast.Import | ast.ImportFrom):
                self.check_import(node)
            elif isinstance(node, ast.ClassDef):
                self.check_class(node)
            elif not _is_docstring(node):
                raise _reject(
                    f"top-level {type(node).__name__} is not allowed; put everything in the skill class", node
                )

    def check_import(self, node: ast.Import | ast.ImportFrom) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name not in policy.IMPORTABLE:
                    raise _reject(f"import {alias.name!r} is not allowed; only {', '.join(policy.IMPORTABLE)}", node)
                self.bind(alias.asname or alias.name.split(".")[0], node)
            return
        module = node.module or ""
        if node.level or module not in policy.IMPORTABLE:
            raise _reject(f"from {module!r} import is not allowed; only {', '.join(policy.IMPORTABLE)}", node)
        members = self.module_members(module)
        for alias in node.names:
            if alias.name == "*" or alias.name not in members:
                raise _reject(f"{module} has no importable name {alias.name!r} for skill code", node)
            self.bind(alias.asname or alias.name, node)

    @staticmethod
    def module_members(module: str) -> frozenset[str]:
        return {
            "jax": policy.JAX_NAMES,
            "jax.numpy": policy.JNP_NAMES,
            "jax.lax": policy.LAX_NAMES,
            "typing": policy.TYPING_NAMES,
            policy.HELPERS_MODULE: policy.helper_names(),
        }[module]

    def check_class(self, node: ast.ClassDef) -> None:
        if node.bases or node.keywords or node.decorator_list:
            raise _reject("the skill class may not have base classes, keywords or decorators", node)
        for item in node.body:
            if isinstance(item, ast.FunctionDef):
                self.check_method(item)
            elif isinstance(item, ast.Assign) and all(isinstance(t, ast.Name) for t in item.targets):
                if not _is_literal(item.value) or _holds_string(item.value):
                    raise _reject("class attributes may only be literal numbers (or tuples of them)", item)
                for target in item.targets:
                    _check_identifier(target.id, target, "class attribute")
            elif not (_is_docstring(item) or isinstance(item, ast.Pass)):
                raise _reject(
                    f"{type(item).__name__} in the class body is not allowed; only methods and constants", item
                )

    def check_method(self, node: ast.FunctionDef) -> None:
        _check_identifier(node.name, node, "method")
        if node.decorator_list:
            raise _reject(f"method {node.name!r} may not have decorators", node)
        params = node.args.posonlyargs + node.args.args
        if not params or params[0].arg != "self":
            raise _reject(f"method {node.name!r} must take self as its first parameter", node)
        self.methods.add(node)
        self.method = node.name
        self.walk(node)
        self.method = None

    # -- nodes --------------------------------------------------------------------------
    def walk(self, root: ast.AST) -> None:
        for node in ast.walk(root):
            if not isinstance(node, _ALLOWED_NODES):
                advice = _NODE_ADVICE.get(type(node)) or "it is not needed in a skill"
                raise _reject(f"{type(node).__name__} is not allowed: {advice}", node)
            check = getattr(self, f"visit_{type(node).__name__}", None)
            if check:
                check(node)

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        if node not in self.methods:
            raise _reject(f"nested function {node.name!r} is not allowed; make it a method", node)
        if node.returns is not None:
            _check_annotation(node.returns)
        if node.body and _is_docstring(node.body[0]):
            self.string_ok.add(id(node.body[0].value))

    def visit_Import(self, node: ast.Import | ast.ImportFrom) -> None:
        raise _reject("imports are allowed only at the top of the module", node)

    visit_ImportFrom = visit_Import

    def visit_Call(self, node: ast.Call) -> None:
        for argument in node.args + [k.value for k in node.keywords]:
            if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
                self.string_ok.add(id(argument))

    def visit_Assign(self, node: ast.Assign) -> None:
        for target in node.targets:
            self.check_store(target, node.value)

    def visit_AugAssign(self, node: ast.AugAssign) -> None:
        self.check_store(node.target, node.value)

    def visit_AnnAssign(self, node: ast.AnnAssign) -> None:
        _check_annotation(node.annotation)
        self.check_store(node.target, node.value)

    def check_store(self, target: ast.AST, value: ast.AST | None) -> None:
        """``self.x = value`` never of a mutable or stateful value."""
        targets = target.elts if isinstance(target, ast.Tuple | ast.List) else [target]
        if not any(isinstance(t, ast.Attribute) for t in targets):
            return
        if value is not None and (stateful := _stateful(value)) is not None:
            raise _reject(f"self may not hold {stateful}: it could change between calls; use a tuple", value)

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        raise _reject("nested classes are not allowed", node)

    def visit_arguments(self, node: ast.arguments) -> None:
        if node.vararg or node.kwarg:
            raise _reject("*args and **kwargs parameters are not allowed", node)
        for default in node.defaults + [d for d in node.kw_defaults if d is not None]:
            if not _is_literal(default):
                raise _reject("parameter defaults must be literal constants", default)

    def visit_arg(self, node: ast.arg) -> None:
        _check_identifier(node.arg, node, "parameter")
        if node.annotation is not None:
            _check_annotation(node.annotation)
        if node.arg == "self" and not self._is_method_self(node):
            raise _reject("'self' may only be the first parameter of a method", node)
        self.bind(node.arg, node)

    def _is_method_self(self, node: ast.arg) -> bool:
        return any((m.args.posonlyargs + m.args.args)[0] is node for m in self.methods)

    def visit_Name(self, node: ast.Name) -> None:
        _check_identifier(node.id, node, "name")
        if node.id == self.class_name:
            raise _reject(f"the class name {node.id!r} may not be used inside the skill; use self", node)
        if isinstance(node.ctx, ast.Store | ast.Del):
            if node.id == "self" or node.id in self.globals:
                raise _reject(f"{node.id!r} may not be reassigned", node)
            self.bind(node.id, node)

    def visit_Attribute(self, node: ast.Attribute) -> None:
        _check_identifier(node.attr, node, "attribute")
        on_self = isinstance(node.value, ast.Name) and node.value.id == "self"
        if isinstance(node.ctx, ast.Store | ast.Del) and not on_self:
            raise _reject(f"only attributes of self may be assigned, not .{node.attr}", node)
        if isinstance(node.ctx, ast.Store | ast.Del) and self.method != "__init__":
            raise _reject(
                "attributes of self may be assigned only in __init__; skills keep no state between calls", node
            )
        if not on_self and node.attr not in self.attributes:
            raise _reject(
                f"attribute .{node.attr} is not available to skill code; use state fields, jnp functions "
                "and the helper library",
                node,
            )

    def visit_Subscript(self, node: ast.Subscript) -> None:
        if not isinstance(node.ctx, ast.Load):
            raise _reject("item assignment is not allowed; use jnp arrays' .at[...].set(...)", node)

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, bytes):
            raise _reject("bytes literals are not allowed", node)
        if isinstance(node.value, str) and len(node.value) > MAX_STRING:
            raise _reject(f"string literals are limited to {MAX_STRING} characters", node)
        if isinstance(node.value, str) and id(node) not in self.string_ok:
            raise _reject(
                "strings may only be docstrings or literal arguments of calls; skills compute with "
                "numbers and arrays, not text",
                node,
            )

    def visit_keyword(self, node: ast.keyword) -> None:
        if node.arg is None:
            raise _reject("**unpacking in calls is not allowed", node)
        _check_identifier(node.arg, node, "keyword")

    def bind(self, name: str, node: ast.AST) -> None:
        _check_identifier(name, node, "name")
        if name == self.class_name:
            raise _reject(f"the class name {name!r} may not be rebound", node)
        self.bound.add(name)

    def check_reads(self, tree: ast.Module) -> None:
        known = self.globals | self.bound
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id not in known:
                raise _reject(
                    f"name {node.id!r} is not defined for skill code; available: jax, jnp, the helper library, "
                    "and the builtins " + ", ".join(sorted(policy.BUILTIN_NAMES)),
                    node,
                )


_ITERATOR_BUILTINS = frozenset({"list", "zip", "enumerate"})


def _stateful(value: ast.AST) -> str | None:
    """What in an assigned ``value`` could change between calls, or None."""
    if isinstance(value, ast.List | ast.ListComp):
        return "a list"
    if isinstance(value, ast.GeneratorExp):
        return "a generator"
    if isinstance(value, ast.Call) and isinstance(value.func, ast.Name) and value.func.id in _ITERATOR_BUILTINS:
        return f"the result of {value.func.id}()"
    if isinstance(value, ast.Tuple):
        return next((found for element in value.elts if (found := _stateful(element)) is not None), None)
    if isinstance(value, ast.IfExp):
        return _stateful(value.body) or _stateful(value.orelse)
    return None


def _check_annotation(node: ast.AST) -> None:
    """Annotations are evaluated when the class is defined: only names, attributes and
    subscripts of them (``Tuple[int, Any]``, ``jax.Array``), or None."""
    if isinstance(node, ast.Name) or (isinstance(node, ast.Constant) and node.value is None):
        return
    if isinstance(node, ast.Attribute):
        return _check_annotation(node.value)
    if isinstance(node, ast.Subscript):
        _check_annotation(node.value)
        return _check_annotation(node.slice)
    if isinstance(node, ast.Tuple):
        for element in node.elts:
            _check_annotation(element)
        return
    raise _reject("annotations may only name types, like Tuple[int, Any]; nothing in them may compute", node)


def _is_docstring(node: ast.AST) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def _holds_string(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Constant) and isinstance(n.value, str) for n in ast.walk(node))


def _is_literal(node: ast.AST) -> bool:
    if isinstance(node, ast.Constant):
        return not isinstance(node.value, bytes)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        return _is_literal(node.operand)
    if isinstance(node, ast.Tuple):
        return all(_is_literal(e) for e in node.elts)
    return False


def _single_class(tree: ast.Module) -> str:
    classes = [node for node in tree.body if isinstance(node, ast.ClassDef)]
    if len(classes) != 1:
        raise _reject(f"the code must define exactly one class at top level; found {len(classes)}")
    _check_identifier(classes[0].name, classes[0], "class")
    return classes[0].name


def validate_source(code: str) -> ValidatedSource:
    """Normalise and statically check skill ``code``; raise :class:`StaticRejection`."""
    if not isinstance(code, str) or not code.strip():
        raise StaticRejection("parse", "the code is empty; write the skill class")
    if "\x00" in code:
        raise StaticRejection("parse", "the code contains NUL characters")
    source = normalise_source(code)
    tree = _parse(source)
    _check_size(tree)
    checker = _Checker(_single_class(tree))
    checker.check_module(tree)
    checker.check_reads(tree)
    return ValidatedSource(source, source_hash(source), checker.class_name)
