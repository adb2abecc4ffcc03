"""What each FM role's answer means once parsed (the JSON of ``codesharp fm parse``)."""

from pydantic import BaseModel, Field

ROLES = ("proposer", "implementor", "judge", "mutator", "planner")
CATEGORIES = ("Navigation", "Survival", "Resource Gathering", "Crafting", "Fighting")
HEURISTICS = ("Crossover", "Efficiency", "Simplicity", "Hyperparameters")


class ConditionParsed(BaseModel):
    condition: str = Field(description="Condition c_i: a JAX expression over prev/cur, or its description.")
    prerequisite: str = Field(description="Skill u_i that is active while the condition does not hold.")


class ProposalParsed(BaseModel):
    name: str
    category: str
    description: str
    reward: float = 1.0
    success_condition: str
    conditions: list[ConditionParsed] = []


class ProposerAnswer(BaseModel):
    proposals: list[ProposalParsed]


class ImplementationParsed(BaseModel):
    name: str
    index: int | None
    description: str
    code: str


class Selection(BaseModel):
    name: str
    proposal_index: int
    reason: str


class JudgeAnswer(BaseModel):
    selected: list[Selection] = Field(description="At most two; empty when every proposal is rejected.")
    rejected: dict[int, str] = Field(
        default_factory=dict, description="Why the judge rejected a proposal, by proposal index, where it said."
    )


class MutationParsed(BaseModel):
    name: str
    mutation_name: str
    index: int | None
    mutation_index: int | None
    description: str
    mutation_description: str
    success_condition: str
    reward: float = 1.0
    conditions: list[ConditionParsed] = []


class PlanParsed(BaseModel):
    name: str
    description: str
    code: str
