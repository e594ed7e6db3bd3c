"""Training, evaluation, checkpoints and run folders: task-agnostic, driven by a task plugin."""
