"""Skill artifacts: the one form in which a skill leaves the sandbox and enters programs.

A skill's Python runs exactly once for its artifact: :func:`export_skill` traces the
whole program (every condition, every prerequisite function, ``_finalize``) in one trace
to a jaxpr, checks that jaxpr (no array beyond :data:`MAX_ARRAY_ELEMENTS` elements, dead
or not; prerequisite indices constant), and exports *the jaxpr* with ``jax.export``,
batched over a symbolic leading dimension, for :data:`PLATFORMS`. The artifact is a JSON
envelope holding the serialized StableHLO and what the compiler needs to know without
running anything: the skill's index, its assigned reward, its prerequisite indices and
the state leaves it reads (by path, so a changed Craftax state is detected, not
misread).

:func:`load_artifact` is the only way back: it deserializes the module and checks its
signature against the envelope and the module text for custom calls (only JAX's own
shape assertions may appear; host callbacks are custom calls). Nothing in it runs skill
Python; the sandbox certificate signs the envelope's hash
(:mod:`codesharp.sharp.acceptance`), so the learner calls only what the sandbox checked.
"""

import base64
import functools
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import export
from jax.extend import core as jax_core

from codesharp.schemas.archive import MAX_ARTIFACT_CHARS
from codesharp.sharp.helpers import shared_helper_calls
from codesharp.sharp.skill import load_trusted_skill

FORMAT = "codesharp-skill-artifact/1"
ENV_NAME = "Craftax-Symbolic-v1"
#: Platforms every artifact is lowered for (the learner may run on either).
PLATFORMS = ("cpu", "cuda")
#: No array in a skill's traced computation (one transition) may hold more elements than
#: this: 12 times a Craftax state's largest leaf (9 x 48 x 48); the library's skills stay
#: under 1,000.
MAX_ARRAY_ELEMENTS = 1 << 18
MAX_CONDITIONS = 32
INT32_MAX = 2**31 - 1
_ALLOWED_CUSTOM_CALLS = frozenset({"shape_assertion"})
_CUSTOM_CALL = re.compile(r"custom_call\s*@([\w.$-]+)|call_target_name\s*=\s*\"([^\"]*)\"")


class ArtifactError(ValueError):
    """A skill that cannot be exported, or bytes that are not a well-formed artifact."""


class ArtifactTooLarge(ArtifactError):
    """A skill whose traced computation holds an array beyond the size bound."""


@functools.cache
def state_template():
    """The shapes and dtypes of one (unbatched) Craftax state, computed without running
    world generation: what skill artifacts are exported for and checked against."""
    from craftax.craftax_env import make_craftax_env_from_name

    env = make_craftax_env_from_name(ENV_NAME, auto_reset=False)
    return jax.eval_shape(lambda key: env.reset_env(key, env.default_params)[1], jax.random.PRNGKey(0))


def template_of(states):
    """:func:`state_template` read off a batch of real states (leading axis), without
    tracing Craftax (the sandbox's check processes, which hold such a batch, save the
    seconds of tracing world generation)."""
    return jax.tree.map(lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf)[1:], leaf.dtype), states)


def input_paths(template) -> tuple[str, ...]:
    """The path of every leaf of ``(prev, cur)``, e.g. ``"cur.inventory.wood"``."""
    leaves = jax.tree_util.tree_flatten_with_path((template, template))[0]
    return tuple(("prev" if path[0].idx == 0 else "cur") + jax.tree_util.keystr(path[1:]) for path, _ in leaves)


def _trace(program, template) -> tuple[jax_core.ClosedJaxpr, list[int]]:
    """One trace of the whole skill on (prev, cur): its jaxpr over the flat leaves, and
    the constant prerequisite indices its prerequisite functions returned."""
    treedef = jax.tree_util.tree_structure((template, template))
    prerequisites: list[int] = []

    def transition(*leaves):
        prev, cur = jax.tree_util.tree_unflatten(treedef, leaves)
        states = (prev, cur)
        with shared_helper_calls():
            conds = [jnp.asarray(fn(states), bool).reshape(()) for fn in program.cond_fns]
            prerequisites[:] = [constant_index(fn(states), i) for i, fn in enumerate(program.prereq_fns, start=1)]
            _, reward, done = program._finalize(prev, cur)
        conds = jnp.stack(conds) if conds else jnp.zeros((0,), bool)
        return conds, jnp.asarray(reward, jnp.float32).reshape(()), jnp.asarray(done, bool).reshape(())

    leaves = jax.tree_util.tree_leaves((template, template))
    return jax.make_jaxpr(transition)(*leaves), prerequisites


def constant_index(value, position: int) -> int:
    """The index a prerequisite function returned while tracing; it must be constant."""
    first = value[0] if isinstance(value, tuple) and len(value) == 3 else None
    try:
        array = np.asarray(first)
        index = int(array.reshape(()))
    except Exception:  # noqa: BLE001 - tracers refuse conversion in several ways
        raise ArtifactError(
            f"prerequisite function {position} must return a constant (index, 0.0, False) like "
            "`return 5, 0.0, False`; the index may not depend on the state"
        ) from None
    if array.dtype.kind not in "iu" or not 0 <= index <= INT32_MAX:
        raise ArtifactError(f"prerequisite function {position} returns index {first!r}; it must be a non-negative int")
    return index


def largest_array(closed: jax_core.ClosedJaxpr) -> tuple[int, str]:
    """(elements, description) of the largest array anywhere in ``closed``: constants and
    every value any equation produces, in every nested computation, used or dead."""
    best = (0, "")
    for const in closed.consts:
        size = int(np.size(const))
        if size > best[0]:
            best = (size, f"a constant of shape {tuple(np.shape(const))}")
    stack = [closed.jaxpr]
    while stack:
        jaxpr = stack.pop()
        for eqn in jaxpr.eqns:
            for var in eqn.outvars:
                shape = tuple(getattr(var.aval, "shape", ()))
                size = int(np.prod(shape, dtype=np.int64))
                if size > best[0]:
                    best = (size, f"the result of {eqn.primitive.name}, shape {shape}")
            stack.extend(jax_core.jaxprs_in_params(eqn.params))
    return best


def _used_inputs(jaxpr: jax_core.Jaxpr) -> list[int]:
    referenced = {id(v) for eqn in jaxpr.eqns for v in eqn.invars} | {id(v) for v in jaxpr.outvars}
    return [i for i, var in enumerate(jaxpr.invars) if id(var) in referenced]


def refuse_custom_calls(module_text: str) -> None:
    """Raise unless every custom call in the StableHLO text is one JAX itself inserts."""
    for match in _CUSTOM_CALL.finditer(module_text):
        target = match.group(1) or match.group(2)
        if target not in _ALLOWED_CUSTOM_CALLS:
            raise ArtifactError(
                f"the exported program calls {target!r}; custom calls and host callbacks are not allowed"
            )


def export_skill(program, template, *, max_elements: int = MAX_ARRAY_ELEMENTS) -> str:
    """The artifact (a JSON envelope) of a skill ``program`` over states shaped like
    ``template`` (:func:`state_template`). Runs the program's Python once, to trace it."""
    closed, prerequisites = _trace(program, template)
    elements, what = largest_array(closed)
    if elements > max_elements:
        raise ArtifactTooLarge(
            f"the skill computes {what} ({elements:,} elements); at most {max_elements:,} are allowed, "
            "even for values it never uses"
        )
    if len(prerequisites) != len(program.cond_fns):
        raise ArtifactError(f"{len(program.cond_fns)} conditions but {len(prerequisites)} prerequisite functions")
    paths = input_paths(template)
    flat = jax.tree_util.tree_leaves((template, template))
    used = _used_inputs(closed.jaxpr)

    def batched(*used_leaves):
        def one(*values):
            full = [jnp.zeros(leaf.shape, leaf.dtype) for leaf in flat]
            for i, value in zip(used, values, strict=True):
                full[i] = value
            return tuple(jax_core.jaxpr_as_fun(closed)(*full))

        return jax.vmap(one)(*used_leaves)

    (batch,) = export.symbolic_shape("b")
    specs = [jax.ShapeDtypeStruct((batch, *flat[i].shape), flat[i].dtype) for i in used]
    exported = export.export(jax.jit(batched), platforms=PLATFORMS)(*specs)
    refuse_custom_calls(exported.mlir_module())
    envelope = {
        "format": FORMAT,
        "skill_index": int(program.parent_skill_index),
        "assigned_reward": float(program.assigned_reward),
        "prerequisites": prerequisites,
        "inputs": [paths[i] for i in used],
        "jax": jax.__version__,
        "module": base64.b64encode(exported.serialize()).decode("ascii"),
    }
    artifact = json.dumps(envelope, separators=(",", ":"))
    if len(artifact) > MAX_ARTIFACT_CHARS:
        raise ArtifactTooLarge(
            f"the skill's artifact is {len(artifact):,} characters; at most {MAX_ARTIFACT_CHARS:,} "
            f"are allowed (its constants and program are {len(artifact) - MAX_ARTIFACT_CHARS:,} "
            "too many)"
        )
    return artifact


def export_trusted(code: str, template) -> str:
    """The artifact of skill ``code`` the project itself wrote (seeds, benches, tests)."""
    return export_skill(load_trusted_skill(code), template)


def artifact_hash(artifact: str) -> str:
    return hashlib.sha256(artifact.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class SkillArtifact:
    """A loaded artifact. :meth:`evaluate` runs the skill on a batch of transitions."""

    skill_index: int
    assigned_reward: float
    prerequisites: tuple[int, ...]
    inputs: tuple[str, ...]
    exported: Any

    @property
    def num_conditions(self) -> int:
        return len(self.prerequisites)

    def evaluate(self, leaves: Mapping[str, jax.Array]) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(conds [B, M] bool, reward [B] float32, done [B] bool) from ``leaves``, the
        batched state leaves by :func:`input_paths` path."""
        return self.exported.call(*(leaves[path] for path in self.inputs))


def _field(envelope: dict, name: str, kind):
    value = envelope.get(name)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ArtifactError(f"artifact field {name!r} is missing or not a {getattr(kind, '__name__', kind)}")
    return value


def _load_envelope(artifact: str) -> dict:
    if not isinstance(artifact, str) or not artifact:
        raise ArtifactError("no artifact: this version was never exported by a sandbox")
    if len(artifact) > MAX_ARTIFACT_CHARS:
        raise ArtifactError(f"the artifact is {len(artifact):,} characters; at most {MAX_ARTIFACT_CHARS:,} are allowed")
    try:
        envelope = json.loads(artifact)
    except ValueError as error:
        raise ArtifactError(f"the artifact is not JSON: {error}") from None
    if not isinstance(envelope, dict) or envelope.get("format") != FORMAT:
        raise ArtifactError(f"the artifact is not in format {FORMAT!r}")
    return envelope


def _check_signature(exported, inputs: Sequence[str], template_avals: Mapping[str, Any], width: int) -> None:
    if len(exported.in_avals) != len(inputs):
        raise ArtifactError(f"the module takes {len(exported.in_avals)} inputs, the envelope names {len(inputs)}")
    for path, aval in zip(inputs, exported.in_avals, strict=True):
        expected = template_avals.get(path)
        if expected is None:
            raise ArtifactError(f"the skill reads {path}, which this Craftax state does not have")
        if tuple(aval.shape[1:]) != tuple(expected.shape) or aval.dtype != expected.dtype:
            raise ArtifactError(
                f"the skill reads {path} as {aval.dtype}{list(aval.shape[1:])}, but this Craftax state has "
                f"{expected.dtype}{list(expected.shape)}"
            )
    wanted = (("conditions", jnp.bool_, (width,)), ("reward", jnp.float32, ()), ("done", jnp.bool_, ()))
    if len(exported.out_avals) != 3:
        raise ArtifactError("the module must return (conditions, reward, done)")
    for aval, (label, dtype, shape) in zip(exported.out_avals, wanted, strict=True):
        if aval.dtype != dtype or tuple(aval.shape[1:]) != shape:
            raise ArtifactError(
                f"the module returns {label} as {aval.dtype}{list(aval.shape[1:])} per transition; "
                f"the envelope says {np.dtype(dtype)}{list(shape)}"
            )


def load_artifact(artifact: str, template) -> SkillArtifact:
    """Deserialize and check ``artifact`` for states shaped like ``template``; runs nothing."""
    envelope = _load_envelope(artifact)
    index = _field(envelope, "skill_index", int)
    reward = _field(envelope, "assigned_reward", float | int)
    prerequisites = _field(envelope, "prerequisites", list)
    inputs = _field(envelope, "inputs", list)
    if not 0 <= index <= INT32_MAX or len(prerequisites) > MAX_CONDITIONS:
        raise ArtifactError("the artifact's skill index or condition count is out of range")
    if not all(isinstance(p, int) and not isinstance(p, bool) and 0 <= p <= INT32_MAX for p in prerequisites):
        raise ArtifactError("the artifact's prerequisite indices must be non-negative ints")
    if not all(isinstance(p, str) for p in inputs):
        raise ArtifactError("the artifact's inputs must be state paths")
    try:
        exported = export.deserialize(bytearray(base64.b64decode(_field(envelope, "module", str), validate=True)))
        text = exported.mlir_module()
    except Exception as error:  # noqa: BLE001 - corrupt bytes fail in many ways
        raise ArtifactError(f"the artifact's module does not deserialize: {type(error).__name__}: {error}") from None
    refuse_custom_calls(text)
    if not set(PLATFORMS) <= set(exported.platforms):
        raise ArtifactError(f"the module is lowered for {exported.platforms}, not for {PLATFORMS}")
    avals = dict(zip(input_paths(template), jax.tree_util.tree_leaves((template, template)), strict=True))
    _check_signature(exported, inputs, avals, len(prerequisites))
    return SkillArtifact(index, float(reward), tuple(prerequisites), tuple(inputs), exported)
