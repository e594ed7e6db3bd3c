"""Helpers of the task accuracy tests: train a model on one fixed batch, predict with it in eval mode."""

import pytest
import torch


def _fit(task, model, batch, *, steps: int, lr: float) -> None:
    """``steps`` AdamW steps of the task's training loss on ``batch`` (the model stays in train mode)."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr)
    for step in range(steps):
        loss, _ = task.training_loss(model, batch, step=step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def _predict(task, model, batch) -> dict:
    """``task.predict`` in eval mode without gradients; the model is back in train mode afterwards."""
    model.eval()
    with torch.no_grad():
        prediction = task.predict(model, batch)
    model.train()
    return prediction


@pytest.fixture
def fit():
    return _fit


@pytest.fixture
def predict():
    return _predict
