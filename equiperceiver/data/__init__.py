"""Everything that brings data into the framework, behind one view structure (:class:`Views`)."""

from equiperceiver.data.views import Views

__all__ = ["Views"]
