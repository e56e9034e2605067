"""Importers of real 3D scene annotations: SUN RGB-D 3D boxes, the NYUD2 labeled set, Guo-Hoiem NYUCAD.

Each ``import_*`` function converts a whole source (a batch), goes on past bad items and returns an
:class:`ImportReport` saying what was converted and what was skipped, and why. See docs/importers.md.
"""

from ._common import ImportReport
from .sunrgbd import CLASS_MAP as SUNRGBD_CLASS_MAP
from .sunrgbd import import_sunrgbd

__all__ = ["SUNRGBD_CLASS_MAP", "ImportReport", "import_sunrgbd"]
