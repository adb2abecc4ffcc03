"""Training logs: TensorBoard event files (tensorboardX), optionally Weights & Biases.

Scalars per logged update: losses, entropy, mean reward, steps per second, and each
skill's success rate ρ under ``rho/<SkillName>``.
"""

from collections.abc import Mapping
from pathlib import Path


class TrainingLog:
    """Writes scalars to ``directory`` (TensorBoard) and, with ``wandb_project``, to W&B."""

    def __init__(self, directory: str | Path, tensorboard: bool = True, wandb_project: str = "", run_name: str = ""):
        self.directory = Path(directory)
        self.writer = None
        self.wandb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(self.directory))
        if wandb_project:
            try:
                import wandb
            except ImportError as error:
                raise RuntimeError(
                    "learner.wandb_project is set but wandb is not installed: pip install wandb"
                ) from error
            self.wandb = wandb.init(project=wandb_project, name=run_name or None, dir=str(self.directory), reinit=True)

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Write ``values`` (tag -> number) at environment step ``step`` to TensorBoard and,
        when configured, to Weights & Biases."""
        if self.writer is not None:
            for name, value in values.items():
                self.writer.add_scalar(name, float(value), step)
            self.writer.flush()
        if self.wandb is not None:
            self.wandb.log(dict(values), step=step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.finish()
