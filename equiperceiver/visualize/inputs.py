"""One input sample of a trained model's task, as a batch of one, for the pictures."""

from __future__ import annotations

from equiperceiver.config import ConfigError


def load_sample(trained, *, data: str | None = None, index: int = 0) -> dict:
    """Item ``index`` of the task's evaluation data (``data``: a source the task reads, as ``eval --data``;
    None: the run's own evaluation data, for the shipped models generated scenes) collated to a batch of
    one. The task must feed the model posed views (``batch["views"]``); ConfigError naming the argument
    otherwise or for an ``index`` outside the data."""
    from equiperceiver.containers import Views

    if trained.task.inputs is not Views:
        raise ConfigError(
            f"RUN_OR_PRETRAINED: the pictures need a model of posed views; {trained.path} was trained on "
            f"task {trained.spec.name}, whose inputs are {trained.task.inputs.__name__}"
        )
    dataset = trained.task.build_dataset("eval", source=data)
    if not 0 <= index < len(dataset):
        raise ConfigError(f"--index: expected 0 to {len(dataset) - 1} (the evaluation data), got {index}")
    return trained.task.collate([dataset[index]])
