"""Novel-view depth: N posed input views in, metric depth of a camera that is not an input out."""

from .task import TASK

__all__ = ["TASK"]
