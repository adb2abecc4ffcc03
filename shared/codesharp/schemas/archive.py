"""Request and response schemas of the archive service's REST API.

Named by role, as in the FastAPI template: ``...Create`` is what a client sends to make a
record, ``...Update`` changes one, ``...Public`` is what the service returns. The archive
service validates requests with them and the typed client parses responses with them, so
both sides share one definition.
"""

import hashlib
import hmac
import json
import math
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Generic, TypeVar

from pydantic import AfterValidator, AliasPath, BaseModel, BeforeValidator, ConfigDict, Field, field_validator

MAX_CODE_CHARS = 65_536
MAX_ASSIGNED_REWARD = 10.0  # codesharp.sharp.policy.MAX_REWARD (the archive does not import the SHARP core)
MAX_ARTIFACT_CHARS = 2 * 1024 * 1024
"""The largest skill artifact: the one bound the sandbox (``codesharp.sharp.artifact``), the
schema and the archive's request limit (:data:`MAX_WRITE_BYTES`) all hold."""
MAX_TEXT_CHARS = 8_192
MAX_CONDITIONS = 64
MAX_EMBEDDING_DIM = 4_096
FLOAT32_MAX = 3.4028234663852886e38
"""The largest float32: an embedding component beyond it would be stored as infinity."""
MAX_WRITE_BYTES = (
    2 * MAX_ARTIFACT_CHARS
    + 6 * (MAX_CODE_CHARS + (MAX_CONDITIONS + 4) * MAX_TEXT_CHARS)
    + 32 * MAX_EMBEDDING_DIM
    + 64 * 1024
)
"""The archive's default request limit (7.75 MiB): a skill's write with every field at its
bound still fits as the typed client sends it (JSON, UTF-8: an artifact's ASCII at most
doubles, any other character takes at most 6 bytes), so whatever the sandbox certifies the
archive takes."""
MAX_PAGE_SIZE = 500
MAX_INDEX = 1_000_000

SkillName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=80,
        pattern=r"^[A-Za-z][A-Za-z0-9_]*$",
        description="Unique skill name: a letter, then letters, digits or underscores.",
    ),
]
Text = Annotated[str, Field(max_length=MAX_TEXT_CHARS)]
ClientKey = Annotated[
    str,
    Field(
        min_length=1,
        max_length=200,
        description="Idempotency key chosen by the client: resending the same key returns "
        "the record made the first time instead of a duplicate.",
    ),
]
INT32_MAX = 2**31 - 1
Count = Annotated[int, Field(ge=0, le=INT32_MAX)]  # iterations, numbers (32-bit columns)
BigCount = Annotated[int, Field(ge=0, le=2**63 - 1)]  # steps, episodes, tokens
RecordRef = Annotated[int, Field(ge=1, le=INT32_MAX)]
Rate = Annotated[float, Field(ge=0.0, le=1.0)]


MAX_JSON_DEPTH = 32
"""How deeply a free-form JSON field (a proposal's payload, a run's config) may nest."""
MAX_JSON_BYTES = 256 * 1024
"""The largest free-form JSON field, as compact JSON."""


def storable_text(value: str) -> str:
    """``value`` if every database and JSON encoder can hold it: no NUL (PostgreSQL's text
    and jsonb refuse it) and no lone surrogate (it has no UTF-8 form, so no JSON answer
    could carry it); else ValueError saying which."""
    if "\x00" in value:
        raise ValueError("must not contain NUL (\\x00) characters")
    if not value.isascii():
        try:
            value.encode()
        except UnicodeEncodeError:
            raise ValueError("must not contain lone surrogates (\\ud800-\\udfff): no UTF-8 form") from None
    return value


def _check_json(value: Any, where: str, depth: int) -> None:
    """ValueError naming where ``value`` holds what cannot be stored (see :func:`_storable_json`)."""
    place = where or "the top"
    if depth > MAX_JSON_DEPTH:
        raise ValueError(f"nests deeper than {MAX_JSON_DEPTH} levels at {place}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"holds {value} at {place}: JSON has no such number")
    texts = [value] if isinstance(value, str) else list(value) if isinstance(value, dict) else []
    for text in texts:
        try:
            storable_text(text)
        except ValueError as error:
            raise ValueError(f"{'a key' if isinstance(value, dict) else 'text'} at {place} {error}") from None
    if isinstance(value, dict):
        for key, item in value.items():
            _check_json(item, f"{where}.{key}" if where else key, depth + 1)
    elif isinstance(value, list | tuple):
        for position, item in enumerate(value):
            _check_json(item, f"{where}[{position}]", depth + 1)


def _storable_json(value: dict[str, Any]) -> dict[str, Any]:
    """A free-form JSON object a request may store: text every encoder holds, finite
    numbers, at most :data:`MAX_JSON_DEPTH` deep and :data:`MAX_JSON_BYTES` long."""
    _check_json(value, "", 1)
    size = len(json.dumps(value, separators=(",", ":")))
    if size > MAX_JSON_BYTES:
        raise ValueError(f"is {size} bytes as JSON; at most {MAX_JSON_BYTES}")
    return value


def _readable_json(value: Any, depth: int = 1) -> Any:
    """A stored JSON value as an answer can carry it, whatever a row holds (written before
    requests were checked): lone surrogates become U+FFFD, non-finite numbers null, and
    what nests deeper than :data:`MAX_JSON_DEPTH` the text "(nested too deeply)"."""
    if depth > MAX_JSON_DEPTH:
        return "(nested too deeply)"
    if isinstance(value, str):
        return value if value.isascii() else "".join("\ufffd" if 0xD800 <= ord(c) <= 0xDFFF else c for c in value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {_readable_json(str(k), depth): _readable_json(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_readable_json(v, depth + 1) for v in value]
    return value


JsonObject = Annotated[dict[str, Any], AfterValidator(_storable_json)]
"""A free-form JSON object in a request (payloads, configs, metadata)."""
StoredJson = Annotated[dict[str, Any], BeforeValidator(_readable_json)]
"""A free-form JSON object in an answer: always readable (see :func:`_readable_json`)."""


class RequestModel(BaseModel):
    """Requests reject unknown fields so a typo is an error, not silently ignored, and
    text no database or JSON answer could hold (:func:`storable_text`)."""

    model_config = ConfigDict(extra="forbid")

    @field_validator("*", mode="after")
    @classmethod
    def _storable(cls, value: Any) -> Any:
        if isinstance(value, str):
            return storable_text(value)
        if isinstance(value, list):
            for item in value:
                if isinstance(item, str):
                    storable_text(item)
        return value


class PublicModel(BaseModel):
    """What the service answers. The service validates it from its database rows
    (``from_attributes``): a field that is not the row's attribute of the same name says
    where it is read (``validation_alias``, e.g. the name of a related skill); a client
    reads the JSON by the field's own name."""

    model_config = ConfigDict(from_attributes=True, validate_by_name=True)

    @field_validator("*", mode="after")
    @classmethod
    def _readable(cls, value: Any) -> Any:
        """Text a row holds from before requests were checked is answered, not a 500."""
        return _readable_json(value) if isinstance(value, str) else value


def elite(field: str) -> AliasPath:
    """A skill's field read from its elite version."""
    return AliasPath("elite", field)


class SkillOrigin(StrEnum):
    seed = "seed"
    proposal = "proposal"
    mutation = "mutation"
    imported = "import"


class MutationHeuristic(StrEnum):
    """The four mutation heuristics of paper Section I."""

    crossover = "Crossover"
    efficiency = "Efficiency"
    simplicity = "Simplicity"
    hyperparameters = "Hyperparameters"


class Order(StrEnum):
    """The order of a listing by record id."""

    asc = "asc"
    desc = "desc"


class ProposalStatus(StrEnum):
    """Stages a skill proposal passes through (paper §2.3)."""

    parsed = "parsed"
    implemented = "implemented"
    implement_failed = "implement_failed"
    compile_failed = "compile_failed"
    judged_out = "judged_out"
    learnability_failed = "learnability_failed"
    archive_refused = "archive_refused"
    """Learnable, but the archive refused its write (its reason is the proposal's error)."""
    accepted = "accepted"


class IterationPhase(StrEnum):
    discovery = "discovery"
    refinement = "refinement"
    training = "training"
    done = "done"


class IterationStatus(StrEnum):
    running = "running"
    completed = "completed"
    failed = "failed"


class RunStatus(StrEnum):
    running = "running"
    completed = "completed"
    failed = "failed"
    stopped = "stopped"


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


# --------------------------------------------------------------------------- skills


class ConditionCreate(RequestModel):
    """One environment condition c_i with its prerequisite skill u_i (paper §2.1)."""

    condition: Annotated[str, Field(min_length=1, max_length=MAX_TEXT_CHARS)]
    prerequisite: SkillName


class ConditionPublic(PublicModel):
    position: int
    condition: str
    prerequisite: str = Field(validation_alias=AliasPath("prerequisite", "name"))
    prerequisite_index: int = Field(validation_alias=AliasPath("prerequisite", "index"))


class VersionCreate(RequestModel):
    """A new version of a skill's program."""

    code: Annotated[str, Field(min_length=1, max_length=MAX_CODE_CHARS)]
    certificate: Annotated[str, Field(max_length=128)] = ""
    """The sandbox's HMAC of the code's content hash and the artifact's hash (empty: never
    accepted by a sandbox); programs load only certified artifacts."""
    artifact: Annotated[str, Field(max_length=MAX_ARTIFACT_CHARS)] = ""
    """The skill exported by the sandbox (``codesharp.sharp.artifact``): what programs run."""
    success_condition: Annotated[str, Field(min_length=1, max_length=MAX_TEXT_CHARS)]
    assigned_reward: Annotated[float, Field(gt=0, le=MAX_ASSIGNED_REWARD)] = 1.0
    conditions: Annotated[list[ConditionCreate], Field(max_length=MAX_CONDITIONS)] = []
    pseudo_code: Annotated[str | None, Field(max_length=MAX_TEXT_CHARS)] = None
    origin: SkillOrigin = SkillOrigin.proposal
    parent_version: RecordRef | None = None
    mutation_heuristic: MutationHeuristic | None = None
    proposal_id: RecordRef | None = None
    mutation_id: RecordRef | None = None
    make_elite: bool = Field(
        default=False,
        description="Make this version the elite. A skill's first version always is.",
    )
    initial_rate: Rate | None = Field(
        default=None,
        description="The version's first success rate (a promoted mutation's zero-shot rate), recorded in the same "
        "write, so a promotion is one write that an interruption cannot split.",
    )

    _reward_is_finite = field_validator("assigned_reward")(_finite)


class QuarantinePut(RequestModel):
    reason: Annotated[str, Field(min_length=1, max_length=MAX_TEXT_CHARS)]


class EmbeddingIn(RequestModel):
    model: Annotated[str, Field(min_length=1, max_length=200)]
    vector: Annotated[list[float], Field(min_length=1, max_length=MAX_EMBEDDING_DIM)]

    @field_validator("vector")
    @classmethod
    def _all_finite(cls, vector: list[float]) -> list[float]:
        if not all(math.isfinite(v) and abs(v) <= FLOAT32_MAX for v in vector):
            raise ValueError(f"every component must be a finite number within ±{FLOAT32_MAX:.4g} (stored as float32)")
        return vector


class EmbeddingPublic(PublicModel):
    skill: str = Field(validation_alias=AliasPath("skill", "name"))
    model: str
    dim: int
    vector: list[float] = Field(validation_alias="values")


class SkillCreate(RequestModel):
    """A new skill with its first version (which becomes the elite)."""

    name: SkillName
    category: Annotated[str, Field(min_length=1, max_length=80)]
    description: Text = ""
    iteration: Count = 0
    index: Annotated[
        int | None,
        Field(ge=0, le=MAX_INDEX, description="Stable index; the next free one if omitted."),
    ] = None
    version: VersionCreate
    embedding: EmbeddingIn | None = None


class VersionPublic(PublicModel):
    number: int
    code: str
    content_hash: str
    certificate: str
    artifact: str | None = Field(None, validation_alias="loaded_artifact")
    """Only when asked for (``?artifacts=true``): it is large."""
    quarantine_reason: str | None = None
    """Why this version is kept out of training (None: it is not)."""
    success_condition: str
    assigned_reward: float
    pseudo_code: str
    conditions: list[ConditionPublic]
    parent_version: int | None = Field(validation_alias="parent_number")
    origin: SkillOrigin
    mutation_heuristic: MutationHeuristic | None
    proposal_id: int | None
    mutation_id: int | None
    is_elite: bool
    success_rate: float | None
    created_at: datetime


class SkillPublic(PublicModel):
    """A skill as listed: its identity plus its elite version."""

    index: int
    name: str
    category: str
    description: str
    iteration: int
    version: int = Field(validation_alias=elite("number"))
    success_rate: float | None = Field(validation_alias=elite("success_rate"))
    prerequisites: list[str] = Field(validation_alias=elite("prerequisite_names"))
    conditions: list[ConditionPublic] = Field(validation_alias=elite("conditions"))
    code: str = Field(validation_alias=elite("code"))
    content_hash: str = Field(validation_alias=elite("content_hash"))
    certificate: str = Field(validation_alias=elite("certificate"))
    artifact: str | None = Field(None, validation_alias=elite("loaded_artifact"))
    """Only when asked for (``?artifacts=true``): it is large."""
    quarantine_reason: str | None = Field(None, validation_alias=elite("quarantine_reason"))
    """Why this version is kept out of training (None: it is not)."""
    success_condition: str = Field(validation_alias=elite("success_condition"))
    assigned_reward: float = Field(validation_alias=elite("assigned_reward"))
    pseudo_code: str = Field(validation_alias=elite("pseudo_code"))
    created_at: datetime


class SkillPage(BaseModel):
    items: list[SkillPublic]
    next_cursor: str | None


class ElitePut(RequestModel):
    version: RecordRef


class SuccessRateIn(RequestModel):
    skill: SkillName
    version: Annotated[int | None, Field(ge=1, le=INT32_MAX, description="Elite version if omitted.")] = None
    value: Rate
    episodes: BigCount = 0
    env_step: BigCount = 0


class SuccessRateBatch(RequestModel):
    rates: Annotated[list[SuccessRateIn], Field(min_length=1, max_length=10_000)]


class SuccessRatePublic(PublicModel):
    skill: str = Field(validation_alias=AliasPath("skill", "name"))
    version: int = Field(validation_alias=AliasPath("version", "number"))
    value: float
    episodes: int
    env_step: int
    recorded_at: datetime


class GraphNode(BaseModel):
    index: int
    name: str
    category: str
    version: int
    success_rate: float | None
    complexity: int = Field(description="C(σ) = 1 + Σ C(prerequisites), paper §3.3.")


class GraphEdge(BaseModel):
    source: str = Field(description="The prerequisite skill.")
    target: str = Field(description="The skill whose condition names it.")
    position: int


class Graph(BaseModel):
    nodes: list[GraphNode]
    edges: list[GraphEdge]


# ------------------------------------------------------------------------ proposals


class LearnabilityRule(StrEnum):
    """What accepted a candidate in its learnability test."""

    rate = "rate"
    """The copy's success rate after training is above ``learner.tau_learn``."""
    progress = "progress"
    """The copy's rate after training is significantly above the agent's before it: the
    Wilson interval after training lies wholly above the one before."""


class MeasuredRate(RequestModel):
    """``successes`` of ``trials`` attempts, with the 95 % Wilson interval [low, high]."""

    rate: Rate
    successes: BigCount
    trials: BigCount
    low: Rate
    high: Rate


class Learnability(RequestModel):
    """A candidate's learnability test (paper §2.3, learning progress): the agent's success
    on fresh worlds before a copy of it trains on the candidate (its zero-shot rate), the
    copy's on the same worlds after, and what the copy achieved while it trained."""

    before: MeasuredRate
    after: MeasuredRate
    while_training: MeasuredRate
    rule: LearnabilityRule | None = Field(description="What accepted it; null: it was not learnable.")
    horizon: Count = Field(description="Steps an attempt could take (learner.learnability_timeout).")
    training_steps: BigCount = Field(description="Environment steps the copy trained.")
    measurement_steps: BigCount = Field(description="Environment steps of the two measurements.")

    @property
    def accepted(self) -> bool:
        return self.rule is not None


class ProposalCreate(RequestModel):
    client_key: ClientKey | None = None
    iteration: Count
    name: Annotated[str, Field(min_length=1, max_length=200)]
    category: Annotated[str, Field(max_length=80)] = ""
    description: Text = ""
    status: ProposalStatus = ProposalStatus.parsed
    payload: JsonObject = {}
    code: Annotated[str | None, Field(max_length=MAX_CODE_CHARS)] = None
    error: Text | None = None
    reason: Text | None = None
    learnability_rate: Rate | None = None


class ProposalUpdate(RequestModel):
    status: ProposalStatus | None = None
    code: Annotated[str | None, Field(max_length=MAX_CODE_CHARS)] = None
    error: Text | None = None
    reason: Text | None = None
    learnability_rate: Rate | None = None
    learnability: Learnability | None = None
    skill: SkillName | None = Field(default=None, description="The skill it became, if accepted.")
    mismatch: list[Annotated[str, Field(max_length=2000)]] | None = Field(
        default=None, max_length=64, description="Where the certified code differs from the proposal's text."
    )


class ProposalPublic(PublicModel):
    id: int
    client_key: str | None
    iteration: int
    name: str
    category: str
    description: str
    status: ProposalStatus
    payload: StoredJson
    code: str | None
    error: str | None
    reason: str | None
    learnability_rate: float | None
    learnability: Learnability | None = Field(
        default=None, description="The learnability test: rates before and after the copy trained, and the rule."
    )
    quarantine_reason: str | None = Field(default=None, description="Set when the skill it became was quarantined.")
    mismatch: list[str] = Field(
        default=[],
        description="Where the certified code differs from the proposal's text "
        "(the archive records what the code says).",
    )
    skill: str | None = Field(validation_alias=AliasPath("skill", "name"))
    history: list[StoredJson]

    @field_validator("mismatch", mode="before")
    @classmethod
    def _none_is_no_mismatch(cls, value: Any) -> Any:
        return [] if value is None else value

    created_at: datetime
    updated_at: datetime


T = TypeVar("T")


class Page(BaseModel, Generic[T]):
    items: list[T]
    next_cursor: str | None


# ------------------------------------------------------------------------ mutations


class MutationCreate(RequestModel):
    client_key: ClientKey | None = None
    iteration: Count
    skill: SkillName
    parent_version: RecordRef
    heuristic: MutationHeuristic
    payload: JsonObject = {}
    rate_before: Rate | None = None


class MutationUpdate(RequestModel):
    version: Annotated[int | None, Field(ge=1, le=INT32_MAX, description="The version it produced.")] = None
    rate_before: Rate | None = None
    rate_after: Rate | None = None
    accepted: bool | None = None
    error: Text | None = None


class MutationPublic(PublicModel):
    id: int
    client_key: str | None
    iteration: int
    skill: str = Field(validation_alias=AliasPath("skill", "name"))
    parent_version: int = Field(validation_alias=AliasPath("parent_version", "number"))
    heuristic: MutationHeuristic
    payload: StoredJson
    version: int | None = Field(validation_alias=AliasPath("version", "number"))
    rate_before: float | None
    rate_after: float | None
    accepted: bool | None
    error: str | None
    quarantine_reason: str | None = Field(default=None, description="Set when the version it produced was quarantined.")
    created_at: datetime
    updated_at: datetime


# ----------------------------------------------------------------------- iterations


class IterationUpsert(RequestModel):
    number: Count
    phase: IterationPhase
    status: IterationStatus = IterationStatus.running


class IterationPublic(PublicModel):
    number: int
    phase: IterationPhase
    status: IterationStatus
    started_at: datetime
    updated_at: datetime
    finished_at: datetime | None


# ------------------------------------------------------------------------- FM calls


class FMCallCreate(RequestModel):
    client_key: ClientKey | None = None
    role: Annotated[str, Field(min_length=1, max_length=40)]
    model: Annotated[str, Field(max_length=200)] = ""
    prompt_hash: Annotated[str, Field(max_length=128)] = ""
    request: JsonObject = {}
    response: Annotated[str | None, Field(max_length=1_000_000)] = None
    reasoning: Annotated[str | None, Field(max_length=1_000_000)] = None
    tokens_in: BigCount = 0
    tokens_out: BigCount = 0
    latency_s: Annotated[float, Field(ge=0.0, le=1e6)] = 0.0
    cache_hit: bool = False
    error: Text | None = None
    iteration: Count | None = None


class FMCallPublic(PublicModel):
    id: int
    client_key: str | None
    role: str
    model: str
    prompt_hash: str
    request: StoredJson
    response: str | None
    reasoning: str | None
    tokens_in: int
    tokens_out: int
    latency_s: float
    cache_hit: bool
    error: str | None
    iteration: int | None
    created_at: datetime


# ---------------------------------------------------------------- runs, checkpoints


class RunCreate(RequestModel):
    client_key: ClientKey
    name: Annotated[str, Field(max_length=200)] = ""
    config: JsonObject = {}


class RunUpdate(RequestModel):
    status: RunStatus


class RunPublic(PublicModel):
    id: int
    client_key: str
    name: str
    config: StoredJson
    status: RunStatus
    started_at: datetime
    updated_at: datetime


class CheckpointCreate(RequestModel):
    step: BigCount
    location: Annotated[str, Field(min_length=1, max_length=4096)]
    metadata: JsonObject = {}


class CheckpointPublic(PublicModel):
    id: int
    step: int
    location: str
    metadata: StoredJson = Field(validation_alias="meta")
    created_at: datetime


# ------------------------------------------------------------------- export/import

EXPORT_FORMAT = "codesharp-archive"
EXPORT_FORMAT_VERSION = 2
SCORE_FORMAT_VERSION = 2  # from this version on, evaluation scores are Table 1's (older ones are scored again)


class ExportedVersion(VersionCreate):
    number: RecordRef
    quarantine_reason: Text | None = None
    content_hash: str | None = None
    is_elite: bool = False
    success_rate: Rate | None = None


class ExportedSkill(RequestModel):
    index: Annotated[int, Field(ge=0, le=MAX_INDEX)]
    name: SkillName
    category: Annotated[str, Field(min_length=1, max_length=80)]
    description: Text = ""
    iteration: Count = 0
    versions: Annotated[list[ExportedVersion], Field(min_length=1)]
    embedding: EmbeddingIn | None = None


class ArchiveDocument(BaseModel):
    """A whole archive as one JSON document, for sharing discovered skill libraries."""

    model_config = ConfigDict(extra="ignore")

    format: str = EXPORT_FORMAT
    format_version: int = EXPORT_FORMAT_VERSION
    exported_at: datetime | None = None
    skills: list[ExportedSkill]
    success_rates: list[SuccessRateIn] = []
    proposals: list[dict[str, Any]] = []
    mutations: list[dict[str, Any]] = []
    iterations: list[dict[str, Any]] = []
    fm_calls: list[dict[str, Any]] = []
    checkpoints: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    evaluations: list[dict[str, Any]] = []
    analyses: list[dict[str, Any]] = []


class ImportResult(BaseModel):
    skills_created: int
    skills_existing: int
    versions_created: int
    versions_existing: int


class Health(BaseModel):
    status: str
    revision: int | None = None


IDENTITY_PURPOSE = b"codesharp archive identity:"


def identity_proof(token: str, challenge: str) -> str:
    """What an archive holding ``token`` answers to ``challenge`` on ``/v1/identity``: a
    client proves it reached its own run's archive before it sends the token."""
    return hmac.new(token.encode(), IDENTITY_PURPOSE + challenge.encode(), hashlib.sha256).hexdigest()


class IdentityProof(BaseModel):
    proof: str | None = Field(description="HMAC-SHA256 of the challenge under the write token; null without one.")
