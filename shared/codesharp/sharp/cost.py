"""What a skill's evaluation costs at the learner's scale, by XLA's own analyses.

The sandbox runs a skill on a few dozen transitions; the learner runs it on every step of
hundreds of environments and the reset pool. So before it accepts a skill, the sandbox
compiles the artifact's evaluation for a batch of ``rows`` transitions (nothing runs) and
reads three measures off the compiled program: FLOPs and bytes accessed (XLA's cost
analysis) and memory (its memory analysis: temporary plus output bytes). The budget of
each measure is ``factor`` times the heaviest skill of the paper's library
(:mod:`codesharp.sharp.library`) in that measure, compiled for the same rows on the same
backend (the sandbox: the CPU).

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
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import jax

from codesharp.sharp.artifact import SkillArtifact, export_trusted, input_paths, load_artifact
from codesharp.sharp.library import library_sources

#: Each measure: (field, how a message names it, its unit).
MEASURES = (("flops", "FLOPs", ""), ("bytes_accessed", "bytes accessed", " B"), ("memory_bytes", "memory", " B"))


@dataclass(frozen=True)
class EvaluationCost:
    """XLA's figures for one compiled evaluation of a batch of transitions."""

    flops: float
    bytes_accessed: float
    memory_bytes: float
    """Temporary plus output bytes of the compiled program."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def heaviest(cls, costs: Iterable["EvaluationCost"]) -> "EvaluationCost":
        """The largest figure of ``costs`` in each measure."""
        costs = list(costs)
        return cls(*(max(getattr(c, field) for c in costs) for field, _, _ in MEASURES))


def evaluation_cost(artifact: SkillArtifact, template, rows: int) -> EvaluationCost:
    """Compile ``artifact``'s evaluation for ``rows`` transitions of states shaped like
    ``template`` (on the default backend) and read its cost; runs nothing."""
    avals = dict(zip(input_paths(template), jax.tree_util.tree_leaves((template, template)), strict=True))
    specs = {path: jax.ShapeDtypeStruct((rows, *avals[path].shape), avals[path].dtype) for path in artifact.inputs}
    compiled = jax.jit(artifact.evaluate).lower(specs).compile()
    analysis = compiled.cost_analysis()
    analysis = (analysis[0] if isinstance(analysis, list | tuple) else analysis) or {}
    memory = compiled.memory_analysis()
    used = (memory.temp_size_in_bytes + memory.output_size_in_bytes) if memory is not None else 0
    return EvaluationCost(float(analysis.get("flops", 0.0)), float(analysis.get("bytes accessed", 0.0)), float(used))


def library_cost(rows: int, template) -> EvaluationCost:
    """The heaviest skill of the paper's library in each measure, at ``rows`` transitions."""
    artifacts = (load_artifact(export_trusted(code, template), template) for _, _, code in library_sources())
    return EvaluationCost.heaviest(evaluation_cost(artifact, template, rows) for artifact in artifacts)


@dataclass(frozen=True)
class CostBudget:
    """At most ``factor`` times ``reference`` (the library's heaviest) in each measure,
    for an evaluation of ``rows`` transitions."""

    rows: int
    factor: float
    reference: EvaluationCost

    def __post_init__(self):
        if self.rows < 1 or not (math.isfinite(self.factor) and self.factor >= 1):
            raise ValueError(f"a cost budget needs rows >= 1 and a finite factor >= 1, got {self.rows}, {self.factor}")

    def limit(self, field: str) -> float:
        return self.factor * getattr(self.reference, field)

    def excess(self, cost: EvaluationCost) -> str | None:
        """Why ``cost`` is over the budget (every measure over it, with how far), or None."""
        over = []
        for field, label, unit in MEASURES:
            used, limit = getattr(cost, field), self.limit(field)
            if used > limit:
                over.append(
                    f"{label} {used:.3g}{unit}, {used / max(limit, 1.0):.3g} times the bound of {limit:.3g}{unit}"
                )
        if not over:
            return None
        return (
            f"evaluating the skill on a batch of {self.rows:,} transitions (the learner's scale) needs "
            f"{'; '.join(over)} (the bound is {self.factor:g} times the paper library's heaviest skill); do less "
            "work per transition: no long loops of array operations, no large intermediate arrays, no work that "
            "does not depend on the state"
        )

    def as_dict(self) -> dict:
        return {"rows": self.rows, "factor": self.factor, "reference": self.reference.as_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> "CostBudget":
        return cls(int(data["rows"]), float(data["factor"]), EvaluationCost(**data["reference"]))
