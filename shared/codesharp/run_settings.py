"""A run's settings as its run directory keeps them (``run.json``), and as they cross to the
run's Ray actors: typed, frozen, read by attribute. Files written before a field existed
read with its default; fields this version does not know are ignored."""

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict


class FMSettings(BaseModel):
    """The FM a run calls: the offline one (``seed``, ``proposer``) or an OpenAI-compatible
    server (``base_url``, ``model``; ``max_tokens``: a ReAct run's answer length)."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    backend: Literal["offline", "openai"] = "offline"
    base_url: str | None = None
    model: str | None = None
    seed: int = 0
    proposer: Literal["generative", "library"] = "library"  # a run from before the generative proposer
    max_tokens: int | None = None


class RunSettings(BaseModel):
    """run.json: what a run directory holds, read by every command that uses it. Fields of
    one kind of run are None in the others'."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    run_dir: str
    key: str  # the sandbox key its skills are certified under
    token: str | None = None  # the archive's write token (None in the file for a running archive's)
    preset: str = "demo"
    config_file: str | None = None
    seed: int = 0
    db: str | None = None  # the archive's database (None: the running archive at archive_url)
    archive_url: str | None = None
    fm: FMSettings = FMSettings()
    agent: str | None = None  # a baseline's (codesharp.schemas.evaluations names them); None: codesharp run
    # codesharp run
    iterations: int | None = None
    ray_address: str | None = None
    ray_token: str | None = None
    # a trained baseline
    steps: int | None = None
    # a ReAct run
    benchmarks: str | None = None
    episodes: int | None = None
    max_steps: int | None = None
    token_budget: int | None = None
    render: str | None = None
    # codesharp eval of an archive export (never written)
    archive_file: str | None = None

    @property
    def path(self) -> Path:
        return Path(self.run_dir)
