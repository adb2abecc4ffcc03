"""The dynamic checks, run inside the isolated child on one skill's validated source.

In order, each failure naming its stage:

- ``static``: the static checks again (the child trusts nothing it is sent);
- ``import``: the module executes in the policy's restricted namespace;
- ``instantiate``: the class instantiates with no arguments; ``parent_skill_index`` is a
  non-negative int32, ``assigned_reward`` a number in ``(0, policy.MAX_REWARD]``; ``cond_fns`` and ``prereq_fns``
  are tuples of callables of equal length (at most ``MAX_CONDITIONS``); ``_finalize`` is callable;
- ``trace``: every condition function and ``_finalize`` traces under ``jax.eval_shape`` on a
  real state;
- ``types``: each condition returns a boolean scalar; each prerequisite function returns
  a constant ``(index, reward, done)`` with a non-negative int index; ``_finalize`` returns
  ``(index, reward, done)`` with a numeric scalar reward and a boolean scalar ``done``, and
  its index, when constant, is ``parent_skill_index``;
- ``export``: the whole skill is traced once more and exported as the artifact programs
  will run (:mod:`codesharp.sharp.artifact`; an array beyond the size bound, used or not,
  is a ``resources`` failure), the artifact is loaded back, and *it* is run on the batch of
  real transitions: its reward must be finite on every one, within ``[0, assigned_reward]``
  and 0 unless the skill succeeds (the promise the learner enforces too). Every later verdict is about
  the artifact, so code that behaves differently in another trace gains nothing;
- ``resources`` (cost): the artifact's evaluation is compiled for the learner's batch of
  transitions (the budget's ``rows``) and XLA's FLOPs, bytes accessed, memory,
  transcendentals and program size must stay within the budget, multiples of the paper
  library's heaviest skill (:mod:`codesharp.sharp.cost`); within them, the compiled program
  is timed at that batch against the library's slowest; the message names each bound
  exceeded and by how much;
- ``archive``: no prerequisite is the skill's own index (archive or not); when an archive
  is given, every prerequisite index is in it and the new edges close no cycle with its own;
- ``resources`` (limits): memory ran out (the parent also reports CPU-time and file-size kills).

A success condition that already holds at reset is accepted with a warning; one that holds
on nearly every sampled real transition, or on nearly every sampled state paired with
itself (nothing happened), is refused at ``types`` (:data:`FARMING_SHARE`).
"""

import time
import traceback
from dataclasses import replace
from typing import Any

import jax
import numpy as np

from codesharp.sharp.artifact import (
    INT32_MAX,
    MAX_CONDITIONS,
    ArtifactError,
    ArtifactTooLarge,
    constant_index,
    export_skill,
    input_paths,
    load_artifact,
    template_of,
)
from codesharp.sharp.compiler import keeps_promise
from codesharp.sharp.cost import CostBudget, EvaluationCost, compile_evaluation, compiled_cost, time_evaluation
from codesharp.sharp.policy import MAX_REWARD, restricted_namespace, valid_assigned_reward
from codesharp.sharp.skill import REQUIRED_ATTRIBUTES, kept_state
from codesharp.sharp.static_check import StaticRejection, validate_source

MAX_ERROR_CHARS = 2_000  # a failure's message, whatever the code put in it (a value's repr can be megabytes)


class CheckFailure(Exception):
    def __init__(self, stage: str, message: str, error: BaseException | None = None):
        super().__init__(bounded(message, MAX_ERROR_CHARS))
        self.stage = stage
        self.error = error


def sanitised_traceback(error: BaseException, limit: int = 2000) -> str:
    """The frames of the skill's own code, and the error; no paths of this machine."""
    frames = [f for f in traceback.extract_tb(error.__traceback__) if f.filename == "<skill>"]
    lines = [f"line {f.lineno}, in {f.name}" for f in frames]
    lines.append(f"{type(error).__name__}: {_short(str(error), 600)}")
    return "\n".join(lines)[-limit:]


def bounded(text: str, limit: int) -> str:
    """``text``, cut to at most ``limit`` characters, saying how many were cut."""
    if len(text) <= limit:
        return text
    note = f" ... ({len(text) - limit:,} more characters cut)"
    return text[: limit - len(note)] + note


def _short(text: str, limit: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(error: BaseException) -> str:
    message = f"{type(error).__name__}: {_short(str(error), 300)}"
    frames = [f for f in traceback.extract_tb(error.__traceback__) if f.filename == "<skill>"]
    where = f" (line {frames[-1].lineno}, in {frames[-1].name})" if frames else ""
    hint = ""
    if isinstance(error, jax.errors.TracerBoolConversionError) or "truth value of an array" in str(error).lower():
        hint = "; inside jit use &, |, ~ or jnp.logical_and/or/not, and jnp.where instead of if/and/or/not"
    elif isinstance(error, jax.errors.ConcretizationTypeError):
        hint = "; a value that depends on the state cannot be used as a Python int, bool or shape"
    return message + where + hint


def _is_resource_error(error: BaseException) -> bool:
    return isinstance(error, MemoryError) or "RESOURCE_EXHAUSTED" in str(error) or "Out of memory" in str(error)


def _guard(stage: str, what: str, thunk):
    try:
        return thunk()
    except CheckFailure:
        raise
    except RecursionError as error:
        raise CheckFailure("resources", f"{what}: recursion too deep; skills must not recurse", error) from None
    except Exception as error:  # noqa: BLE001 - untrusted code may raise anything
        stage = "resources" if _is_resource_error(error) else stage
        raise CheckFailure(stage, f"{what} failed: {_describe(error)}", error) from None


def _scalar(value: Any, kinds: str) -> bool:
    dtype = np.dtype(getattr(value, "dtype", type(value)))
    return tuple(getattr(value, "shape", ())) == () and dtype.kind in kinds


def _instantiate(source: str, class_name: str):
    namespace = restricted_namespace()
    _guard("import", "executing the module", lambda: exec(compile(source, "<skill>", "exec"), namespace))  # noqa: S102
    program = _guard("instantiate", f"{class_name}()", lambda: namespace[class_name]())
    for attribute in REQUIRED_ATTRIBUTES:
        if not hasattr(program, attribute):
            raise CheckFailure("instantiate", f"{class_name} has no {attribute!r}; follow the skill template")
    if (kept := kept_state(program)) is not None:
        raise CheckFailure("instantiate", kept)
    index = program.parent_skill_index
    if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index <= INT32_MAX:
        raise CheckFailure("instantiate", f"parent_skill_index must be a non-negative int, got {index!r}")
    if not valid_assigned_reward(program.assigned_reward):
        raise CheckFailure(
            "instantiate", f"assigned_reward must be a number in (0, {MAX_REWARD:g}], got {program.assigned_reward!r}"
        )
    conds, prereqs = program.cond_fns, program.prereq_fns
    if not isinstance(conds, tuple) or not isinstance(prereqs, tuple):
        raise CheckFailure("instantiate", "cond_fns and prereq_fns must be tuples (of lambdas taking states)")
    if len(conds) != len(prereqs):
        raise CheckFailure(
            "instantiate", f"{len(conds)} condition functions but {len(prereqs)} prerequisite functions; pair them up"
        )
    if len(conds) > MAX_CONDITIONS:
        raise CheckFailure("instantiate", f"{len(conds)} conditions; at most {MAX_CONDITIONS} are allowed")
    if not all(callable(fn) for fn in conds + prereqs) or not callable(program._finalize):
        raise CheckFailure("instantiate", "every entry of cond_fns and prereq_fns, and _finalize, must be callable")
    return program


MAX_TRACED_OPERATIONS = 2_000
"""The most operations (jaxpr equations, nested ones included) a skill's conditions and
success together may trace to: 13 times the library's largest (157, for
PlaceFurnaceAdjacent). A Python loop unrolls into the program, and XLA's compile time and
memory grow with its length, so this is checked while tracing, before anything compiles."""


def _operations(jaxpr) -> int:
    """Equations of ``jaxpr``, those of the jaxprs inside them (branches, calls) included."""
    total = 0
    for equation in jaxpr.eqns:
        total += 1
        for param in equation.params.values():
            for inner in param if isinstance(param, list | tuple) else (param,):
                inner = getattr(inner, "jaxpr", inner)
                if hasattr(inner, "eqns"):
                    total += _operations(inner)
    return total


class _TraceSize:
    """Traces the skill's functions one by one, counting their operations against
    :data:`MAX_TRACED_OPERATIONS`; a function's output shape is what it returns."""

    def __init__(self):
        self.operations = 0

    def shape(self, what: str, fn, *args):
        closed, shape = _guard("trace", what, lambda: jax.make_jaxpr(fn, return_shape=True)(*args))
        self.operations += _operations(closed.jaxpr)
        if self.operations > MAX_TRACED_OPERATIONS:
            raise CheckFailure(
                "resources",
                f"the skill traces to more than {MAX_TRACED_OPERATIONS:,} operations ({self.operations:,} up to "
                f"{what}), 13 times the paper library's largest; a Python loop unrolls into the program "
                "once per iteration: compute over arrays (jnp.any, jnp.where over a whole map) instead",
            )
        return shape


def _check_functions(program, state) -> list[int]:
    states, size = (state, state), _TraceSize()
    for i, fn in enumerate(program.cond_fns, start=1):
        shape = size.shape(f"condition function {i}", fn, states)
        if not _scalar(shape, "b"):
            raise CheckFailure("types", f"condition function {i} must return a boolean scalar, got {_spec(shape)}")
    prerequisites = []
    for i, fn in enumerate(program.prereq_fns, start=1):
        prerequisites.append(_traced_prerequisite(fn, states, f"prerequisite function {i}", i))
    shape = size.shape("_finalize", program._finalize, state, state)
    if not (isinstance(shape, tuple) and len(shape) == 3):
        raise CheckFailure("types", f"_finalize must return (skill_index, reward, done), got {_spec(shape)}")
    if not _scalar(shape[1], "fiub") or not _scalar(shape[2], "b"):
        raise CheckFailure(
            "types", f"_finalize must return a numeric scalar reward and a boolean scalar done, got {_spec(shape)}"
        )
    returned = _guard("trace", "_finalize", lambda: program._finalize(state, state)[0])
    if isinstance(returned, int) and returned != program.parent_skill_index:
        raise CheckFailure("types", f"_finalize returns skill index {returned}, not parent_skill_index")
    return prerequisites


def _spec(tree) -> str:
    return str(
        jax.tree.map(
            lambda leaf: f"{getattr(leaf, 'dtype', type(leaf).__name__)}{list(getattr(leaf, 'shape', []))}", tree
        )
    )


def _traced_prerequisite(fn, states, what: str, position: int) -> int:
    """The index ``fn`` returns while tracing: it must not depend on the state."""
    found: list[int] = []

    def probe(states):
        try:
            found.append(constant_index(fn(states), position))
        except ArtifactError as error:
            raise CheckFailure("types", str(error)) from None
        return 0

    _guard("trace", what, lambda: jax.eval_shape(probe, states))
    return found[0]


def _export(program, template):
    """The skill's artifact, loaded back as programs will load it."""

    def export():
        try:
            artifact = export_skill(program, template)
            return artifact, load_artifact(artifact, template)
        except ArtifactTooLarge as error:
            raise CheckFailure("resources", str(error)) from None
        except ArtifactError as error:
            raise CheckFailure("export", str(error)) from None

    return _guard("export", "exporting the skill", export)


def check_cost(loaded, template, budget: CostBudget) -> EvaluationCost:
    """The cost of ``loaded``'s evaluation at ``budget.rows`` transitions, or a failure
    saying which bounds it exceeds: XLA's figures first (nothing runs), then, within them,
    its measured time (a backstop that does not trust the cost model)."""
    compiled, specs = _guard(
        "resources",
        f"compiling the skill for a batch of {budget.rows:,} transitions",
        lambda: compile_evaluation(loaded, template, budget.rows),
    )
    cost = compiled_cost(compiled)
    if (excess := budget.excess(cost)) is not None:
        raise CheckFailure("resources", excess)
    seconds = _guard(
        "resources",
        f"timing the skill on a batch of {budget.rows:,} transitions",
        lambda: time_evaluation(compiled, specs, give_up_s=10 * budget.limit("seconds")),
    )
    cost = replace(cost, seconds=seconds)
    if (excess := budget.excess(cost)) is not None:
        raise CheckFailure("resources", excess)
    return cost


FARMING_SHARE = 0.9
"""A success that holds on this share of the sampled real transitions, or of the sampled
states paired with themselves (nothing changed), is refused: it pays whatever the agent
does. The paper library's most frequent holds on 36 % and 46 % of them (EatFood)."""


def _run_artifact(loaded, template, prev, cur, resets: int) -> float:
    """Run the artifact on the real transitions and on each state paired with itself; its
    reward must keep the promise and its success must not hold nearly everywhere. The
    share of reset rows where it succeeds."""
    run = jax.jit(loaded.evaluate)

    def evaluate(before, after, what: str):
        leaves = dict(zip(input_paths(template), jax.tree_util.tree_leaves((before, after)), strict=True))
        _conds, reward, done = _guard("export", what, lambda: jax.block_until_ready(run(leaves)))
        return np.asarray(reward), np.asarray(done)

    reward, done = evaluate(prev, cur, "running the exported skill on real transitions")
    check_reward_promise(reward, done, loaded.assigned_reward)
    _, unchanged = evaluate(cur, cur, "running the exported skill on states paired with themselves")
    check_not_farming(done[resets:], unchanged)
    return float(np.mean(done[:resets]))


def check_not_farming(on_transitions: np.ndarray, when_unchanged: np.ndarray) -> None:
    """Refuse a success that holds on nearly every sampled real transition, or on nearly
    every sampled state when nothing changed (see :data:`FARMING_SHARE`)."""
    for holds, where, why in (
        (on_transitions, "sampled real transitions", "it would pay on nearly every step, whatever the agent does"),
        (
            when_unchanged,
            "sampled states paired with themselves (prev == cur: nothing happened)",
            "it holds without the agent doing anything",
        ),
    ):
        if holds.size and holds.mean() >= FARMING_SHARE:
            raise CheckFailure(
                "types",
                f"the success condition holds on {int(holds.sum())} of {holds.size} {where}: {why}; a skill's "
                "success marks an achievement the agent brings about (an inventory count rising, a block placed "
                "or reached, a level entered), not the passage of time or a constant",
            )


def check_reward_promise(reward: np.ndarray, done: np.ndarray, assigned: float) -> None:
    """The reward on each sample transition keeps the skill's promise
    (:func:`~codesharp.sharp.compiler.keeps_promise`), or a failure says how it breaks it."""
    if not np.all(np.isfinite(reward)):
        raise CheckFailure("types", "_finalize returns a reward that is not finite (NaN or inf) on a real transition")
    if keeps_promise(reward, done, assigned).all():
        return
    if np.any(reward < 0):
        problem = f"a negative reward ({float(reward.min()):g})"
    elif np.any(reward > assigned * (1 + 1e-6)):
        problem = f"a reward of {float(reward.max()):g}, above its assigned_reward {assigned:g}"
    else:
        problem = f"a reward of {float(np.abs(reward[~done]).max()):g} on a transition where it does not succeed"
    raise CheckFailure(
        "types",
        f"_finalize returns {problem} on a real transition; a skill pays at most its "
        "assigned_reward and only when it succeeds: reward = jnp.where(success, self.assigned_reward, 0.0)",
    )


def check_archive(index: int, prerequisites: list[int], archive: dict[int, list[int]]) -> None:
    """``archive`` maps each archive skill's index to its prerequisite indices."""
    missing = sorted({p for p in prerequisites if p not in archive and p != index})
    if missing:
        known = ", ".join(str(i) for i in sorted(archive)[:200])
        raise CheckFailure("archive", f"prerequisite indices {missing} are not in the archive (its indices: {known})")
    graph = {**archive, index: list(prerequisites)}
    seen, stack = set(), list(prerequisites)
    while stack:
        node = stack.pop()
        if node == index:
            raise CheckFailure("archive", f"the prerequisites lead back to the skill itself (index {index}): a cycle")
        if node not in seen:
            seen.add(node)
            stack.extend(graph.get(node, ()))


def run_checks(code: str, archive: dict[int, list[int]] | None, batch, budget: CostBudget) -> dict[str, Any]:
    """Check ``code`` on ``batch = (prev, cur, resets)`` and within ``budget``; a JSON-ready result."""
    prev, cur, resets = batch
    timings: dict[str, float] = {}
    result: dict[str, Any] = {"ok": False, "warnings": [], "traceback": ""}
    started = time.perf_counter()
    try:
        try:
            validated = validate_source(code)
        except StaticRejection as error:
            raise CheckFailure(error.stage, str(error)) from None
        result["class_name"] = validated.class_name
        program = _instantiate(validated.source, validated.class_name)
        result.update(skill_index=program.parent_skill_index, num_conditions=len(program.cond_fns))
        timings["instantiate_s"] = time.perf_counter() - started
        first = jax.tree.map(lambda leaf: leaf[0], cur)
        result["prerequisites"] = _check_functions(program, first)
        timings["trace_s"] = time.perf_counter() - started - timings["instantiate_s"]
        template = template_of(cur)  # the states' shapes: no trace of Craftax per check process
        artifact, loaded = _export(program, template)
        if list(loaded.prerequisites) != result["prerequisites"]:
            raise CheckFailure(
                "export",
                "the exported skill's prerequisites differ from its traced ones; "
                "a skill must behave the same every time it is traced",
            )
        timings["export_s"] = time.perf_counter() - started - sum(timings.values())
        result["cost"] = {"rows": budget.rows, **check_cost(loaded, template, budget).as_dict()}
        timings["cost_s"] = time.perf_counter() - started - sum(timings.values())
        at_reset = _run_artifact(loaded, template, prev, cur, resets)
        result.update(success_at_reset=at_reset, artifact=artifact)
        timings["run_s"] = time.perf_counter() - started - sum(timings.values())
        if program.parent_skill_index in result["prerequisites"]:  # with an archive or without
            raise CheckFailure(
                "archive", f"the skill names itself (index {program.parent_skill_index}) as a prerequisite"
            )
        if archive is not None:
            check_archive(program.parent_skill_index, result["prerequisites"], archive)
        if at_reset > 0:
            result["warnings"].append(
                f"the success condition already holds at reset in {at_reset:.0%} of sampled worlds; "
                "the skill would be rewarded for doing nothing"
            )
        result.update(ok=True, stage="accepted", error="")
    except CheckFailure as failure:
        result.update(stage=failure.stage, error=str(failure))
        if failure.error is not None:
            result["traceback"] = sanitised_traceback(failure.error)
    result["timings"] = {k: round(v, 4) for k, v in timings.items()}
    return result
