"""What a skill's evaluation costs at the learner's scale, by XLA's own analyses.

The sandbox runs a skill on a few dozen transitions; the learner runs it on every step of
hundreds of environments and the reset pool. So before it accepts a skill, the sandbox
compiles the artifact's evaluation for a batch of ``rows`` transitions and reads five
measures off the compiled program: FLOPs, bytes accessed and transcendentals (XLA's cost
analysis, which counts sqrt, pow, exp and the like apart from FLOPs), memory (its memory
analysis: temporary plus output bytes) and program size (HLO instructions); within those
bounds it times the program, a backstop that does not trust the cost model. The budget of
each measure is a multiple of the heaviest skill of the paper's library
(:mod:`codesharp.sharp.library`) in that measure, compiled for the same rows on the same
backend (the sandbox: the CPU): ``factor`` times it for work and memory (transcendentals
at least ``factor`` x :data:`TRANSCENDENTALS_PER_ROW` per row, since the library needs
none), :data:`PROGRAM_MULTIPLE` times its size, :data:`TIME_MULTIPLE` times its time.

The default factor (:data:`codesharp.config.DEFAULT_COST_FACTOR`), 1000, is set from
measurements at 1,024 rows (docs/benchmarks.md): the library's heaviest skills need 6.7e5
FLOPs, 1.7e8 bytes accessed and 0.11 MB; a Manhattan distance field over the level map, as
an FM may write for "near a tree", needs 34 times the FLOPs and 260 times the memory;
shapes that are cheap on the check's sample and ruinous at scale (150 elementwise passes
over 2^18 elements, a cumsum chain, 24 live 2^17-element buffers) exceed 1000 times the
library by 92 to 293 times in FLOPs and 30 to 127 times in memory. Bytes accessed is the
loosest measure: XLA counts a whole map for a dynamic slice that reads one cell, so the
library's figure is already large.
"""

import math
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields, replace

import jax
import numpy as np

from codesharp.sharp.artifact import SkillArtifact, export_trusted, input_paths, load_artifact
from codesharp.sharp.library import library_sources

#: Each measure: (field, how a message names it, its unit).
MEASURES = (
    ("flops", "FLOPs", ""),
    ("bytes_accessed", "bytes accessed", " B"),
    ("memory_bytes", "memory", " B"),
    ("transcendentals", "transcendental operations", ""),
    ("instructions", "compiled program size", " HLO instructions"),
    ("seconds", "time", " s"),
)
TRANSCENDENTALS_PER_ROW = 8.0
"""The transcendental allowance per transition that ``factor`` multiplies when the library's
heaviest needs fewer (it needs none): at the default factor, a few passes of sqrt or exp
over a level map per transition, not hundreds."""
PROGRAM_MULTIPLE = 50.0
"""Compiled program size: at most this many times the library's largest (not ``factor``:
size buys no capability, and an unrolled Python loop grows it without bound)."""
TIME_MULTIPLE = 1000.0
"""Measured time: at most this many times the library's slowest, timed the same way."""
TIME_FLOOR_S = 1.0
"""The time bound is never below this, so that a loaded machine (a check beside training,
Ray and other checks on 2 cores ran a library skill in 0.49 s once) cannot fail a skill;
what it is for is the skills that take seconds to minutes per evaluation."""
TIMED_REPEATS = 3


@dataclass(frozen=True)
class EvaluationCost:
    """XLA's figures for one compiled evaluation of a batch of transitions, and its time."""

    flops: float
    bytes_accessed: float
    memory_bytes: float
    """Temporary plus output bytes of the compiled program."""
    transcendentals: float = 0.0
    """sqrt, pow, exp, log, tanh and the like: XLA does not count them as FLOPs."""
    instructions: float = 0.0
    """HLO instructions of the optimised program, fused computations included."""
    seconds: float = 0.0
    """The fastest of :data:`TIMED_REPEATS` runs on zero states (0: not timed)."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def heaviest(cls, costs: Iterable["EvaluationCost"]) -> "EvaluationCost":
        """The largest figure of ``costs`` in each measure."""
        costs = list(costs)
        return cls(*(max(getattr(c, f.name) for c in costs) for f in fields(cls)))


def compile_evaluation(artifact: SkillArtifact, template, rows: int):
    """``artifact``'s evaluation compiled for ``rows`` transitions of states shaped like
    ``template`` (on the default backend), with its input specs; runs nothing."""
    avals = dict(zip(input_paths(template), jax.tree_util.tree_leaves((template, template)), strict=True))
    specs = {path: jax.ShapeDtypeStruct((rows, *avals[path].shape), avals[path].dtype) for path in artifact.inputs}
    return jax.jit(artifact.evaluate).lower(specs).compile(), specs


def compiled_cost(compiled) -> EvaluationCost:
    """XLA's figures for a compiled evaluation (untimed)."""
    analysis = compiled.cost_analysis()
    analysis = (analysis[0] if isinstance(analysis, list | tuple) else analysis) or {}
    memory = compiled.memory_analysis()
    used = (memory.temp_size_in_bytes + memory.output_size_in_bytes) if memory is not None else 0
    instructions = sum(" = " in line for line in compiled.as_text().splitlines())
    return EvaluationCost(
        float(analysis.get("flops", 0.0)),
        float(analysis.get("bytes accessed", 0.0)),
        float(used),
        float(analysis.get("transcendentals", 0.0)),
        float(instructions),
    )


def time_evaluation(compiled, specs, repeats: int = TIMED_REPEATS, give_up_s: float = math.inf) -> float:
    """The fastest of ``repeats`` runs of ``compiled`` on zero states (after one warm run):
    a measure that does not trust the cost model. A warm run slower than ``give_up_s`` is
    the answer at once (no repeats of a program already far over its bound)."""
    inputs = {path: jax.device_put(np.zeros(spec.shape, spec.dtype)) for path, spec in specs.items()}
    started = time.perf_counter()
    jax.block_until_ready(compiled(inputs))
    if (warm := time.perf_counter() - started) > give_up_s:
        return warm
    best = math.inf
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(compiled(inputs))
        best = min(best, time.perf_counter() - started)
    return best


def evaluation_cost(artifact: SkillArtifact, template, rows: int, timed: bool = False) -> EvaluationCost:
    """XLA's figures for ``artifact``'s evaluation at ``rows`` transitions (``timed``: its
    measured time too, which runs it)."""
    compiled, specs = compile_evaluation(artifact, template, rows)
    cost = compiled_cost(compiled)
    return replace(cost, seconds=time_evaluation(compiled, specs)) if timed else cost


def library_cost(rows: int, template) -> EvaluationCost:
    """The heaviest skill of the paper's library in each measure, at ``rows`` transitions."""
    artifacts = (load_artifact(export_trusted(code, template), template) for _, _, code in library_sources())
    return EvaluationCost.heaviest(evaluation_cost(artifact, template, rows, timed=True) for artifact in artifacts)


@dataclass(frozen=True)
class CostBudget:
    """Bounds on an evaluation of ``rows`` transitions, from ``reference`` (the library's
    heaviest in each measure): ``factor`` times it in FLOPs, bytes accessed, memory and
    transcendentals (these at least ``factor`` x :data:`TRANSCENDENTALS_PER_ROW` per row),
    :data:`PROGRAM_MULTIPLE` times its program size and :data:`TIME_MULTIPLE` times its
    time (at least :data:`TIME_FLOOR_S`)."""

    rows: int
    factor: float
    reference: EvaluationCost

    def __post_init__(self):
        if self.rows < 1 or not (math.isfinite(self.factor) and self.factor >= 1):
            raise ValueError(f"a cost budget needs rows >= 1 and a finite factor >= 1, got {self.rows}, {self.factor}")

    def limit(self, field: str) -> float:
        """The bound on measure ``field`` (an EvaluationCost field): ``factor`` x the
        reference for FLOPs and bytes, with a floor for transcendentals, a multiple of
        the reference for program size and time (inf without a reference)."""
        reference = getattr(self.reference, field)
        if field == "transcendentals":
            return self.factor * max(reference, TRANSCENDENTALS_PER_ROW * self.rows)
        if field == "instructions":
            return PROGRAM_MULTIPLE * reference if reference > 0 else math.inf
        if field == "seconds":
            return max(TIME_MULTIPLE * reference, TIME_FLOOR_S) if reference > 0 else math.inf
        return self.factor * reference

    def excess(self, cost: EvaluationCost) -> str | None:
        """Why ``cost`` is over the budget (every measure over it, with how far), or None."""
        over = []
        for field, label, unit in MEASURES:
            used, limit = getattr(cost, field), self.limit(field)
            if used > limit:
                over.append(
                    f"{label} {used:.3g}{unit}, {used / max(limit, 1e-9):.3g} times the bound of {limit:.3g}{unit}"
                )
        if not over:
            return None
        return (
            f"evaluating the skill on a batch of {self.rows:,} transitions (the learner's scale) needs "
            f"{'; '.join(over)} (the bounds are {self.factor:g} times the paper library's heaviest skill in work and "
            f"memory, {PROGRAM_MULTIPLE:g} times its program size, {TIME_MULTIPLE:g} times its time); do less work "
            "per transition: no long loops of array operations or of sqrt, exp or powers, no large intermediate "
            "arrays, no work that does not depend on the state"
        )

    def as_dict(self) -> dict:
        return {"rows": self.rows, "factor": self.factor, "reference": self.reference.as_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> "CostBudget":
        return cls(int(data["rows"]), float(data["factor"]), EvaluationCost(**data["reference"]))
