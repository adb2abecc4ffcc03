"""Schemas of the archive's evaluation records: a benchmark evaluation (paper §3.2) with its
milestone rates and Table 1's score, and the analyses of a run that are not one benchmark's."""

from datetime import datetime
from typing import Annotated

from pydantic import Field, model_validator

from codesharp.evaluation.score import benchmark_score, geometric_mean_score, scores_agree
from codesharp.schemas.archive import (
    INT32_MAX,
    MAX_CODE_CHARS,
    MAX_INDEX,
    BigCount,
    ClientKey,
    Count,
    JsonObject,
    PublicModel,
    Rate,
    RecordRef,
    RequestModel,
    SkillName,
    StoredJson,
)

BenchmarkName = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[a-z][a-z0-9_]*$")]
MilestoneName = Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[a-z][a-z0-9_]*$")]
Percent = Annotated[float, Field(ge=0.0, le=100.0)]


class MilestoneRate(RequestModel):
    """One milestone's success rate over the episodes, with its 95 % Wilson interval."""

    name: MilestoneName
    rate: Rate
    low: Rate
    high: Rate
    successes: Count
    mean_step: Annotated[float | None, Field(ge=0.0)] = None


class MilestoneCoverage(RequestModel):
    """The archive skill whose success condition best matches a milestone (None: none), and
    the skill the solver hands the milestone to (``target``: the covering skill, a stand-in
    on the way to an uncovered milestone, or None where the solver tests no condition for it)."""

    milestone: MilestoneName
    skill: SkillName | None = None
    score: Rate = 0.0
    target: SkillName | None = None


# The agents an evaluation can score (its record's ``agent``): a CODE-SHARP run's, the
# baselines' (a prefix and the benchmark or model), and the ablations' replayed variants.
CODESHARP = "codesharp"
CRAFTAX_REWARDS = "craftax-rewards"
TASK_EXPERT = "task-expert:"
REACT = "react:"
ABLATION = "ablation:"
ABLATION_VARIANTS = ("full", "no-os", "no-sr-os", "no-oe-sr-os")

AgentName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=200,
        pattern=rf"^({CODESHARP}|{CRAFTAX_REWARDS}|{TASK_EXPERT}[a-z][a-z0-9_]*|{REACT}[^\s]+|"
        rf"{ABLATION}({'|'.join(ABLATION_VARIANTS)}))$",
        description="Who was evaluated: codesharp, craftax-rewards, task-expert:<benchmark>, react:<model> or "
        "ablation:<variant> (codesharp ablate).",
    ),
]


class EvaluationCreate(RequestModel):
    """A benchmark evaluation (paper §3.2): an agent of one checkpoint on seeded worlds, a
    CODE-SHARP agent following the planner's solver, a baseline acting on its own."""

    client_key: ClientKey | None = None
    run_id: RecordRef | None = None
    agent: AgentName = CODESHARP
    benchmark: BenchmarkName
    checkpoint_step: BigCount = Field(description="The learner's update count at the checkpoint evaluated.")
    env_step: BigCount = 0
    iteration: Count | None = None
    archive_revision: BigCount = 0
    skills: Annotated[int, Field(ge=0, le=MAX_INDEX)] = Field(0, description="Skills in the evaluated archive.")
    episodes: Annotated[int, Field(ge=1, le=INT32_MAX)]
    max_steps: Annotated[int, Field(ge=1, le=INT32_MAX)]
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    health_floor: Annotated[float, Field(ge=0.0, le=1e3)] = 0.0
    score: Percent = Field(description="Table 1's score of the milestone rates: exp(mean ln(1 + 100 r)) - 1.")
    score_unfloored: Percent = Field(description="The plain geometric mean of the milestone rates, in percent.")
    milestones: Annotated[list[MilestoneRate], Field(min_length=1, max_length=64)]
    reached_at: Annotated[list[list[int]], Field(max_length=100_000)] = Field(
        [], description="Per episode, the step each milestone was reached at in order (-1: not reached)."
    )
    coverage: Annotated[list[MilestoneCoverage], Field(max_length=64)] = []
    solver_code: Annotated[str, Field(max_length=MAX_CODE_CHARS)] = ""
    solver_certificate: Annotated[str, Field(max_length=128)] = ""
    planner: JsonObject = Field({}, description="Who planned the solver: backend, model, attempts, FM call slot.")

    @model_validator(mode="after")
    def _scores_follow_from_the_rates(self):
        rates = [m.rate for m in self.milestones]
        for field, expected in (("score", benchmark_score(rates)), ("score_unfloored", geometric_mean_score(rates))):
            if not scores_agree(getattr(self, field), expected):
                raise ValueError(
                    f"{field} {getattr(self, field):.4f} does not follow from the milestone rates "
                    f"(expected {expected:.4f}; score is exp(mean ln(1 + 100 r)) - 1, score_unfloored "
                    "the plain geometric mean in percent)"
                )
        return self


class EvaluationPublic(PublicModel):
    id: int
    client_key: str | None
    run_id: int | None
    agent: str
    benchmark: str
    checkpoint_step: int
    env_step: int
    iteration: int | None
    archive_revision: int
    skills: int
    episodes: int
    max_steps: int
    seed: int
    health_floor: float
    score: float
    score_unfloored: float
    milestones: list[MilestoneRate]
    reached_at: list[list[int]]
    coverage: list[MilestoneCoverage]
    solver_code: str
    solver_certificate: str
    planner: StoredJson
    created_at: datetime


# ----------------------------------------------------------------------- analyses


class AnalysisCreate(RequestModel):
    """The result of an analysis of a run that is not one benchmark's evaluation, e.g. the
    refinement gain (paper §3.4: each refined skill's first version against its elite)."""

    client_key: ClientKey | None = None
    run_id: RecordRef | None = None
    kind: Annotated[
        str,
        Field(
            min_length=1,
            max_length=40,
            pattern=r"^[a-z][a-z0-9_-]*$",
            description="What was analysed, e.g. refinement.",
        ),
    ]
    checkpoint_step: BigCount = Field(0, description="The learner's update count of the agent analysed.")
    env_step: BigCount = 0
    payload: JsonObject = Field(description="The figures, as the analysis defines them.")


class AnalysisPublic(PublicModel):
    id: int
    client_key: str | None
    run_id: int | None
    kind: str
    checkpoint_step: int
    env_step: int
    payload: StoredJson
    created_at: datetime
