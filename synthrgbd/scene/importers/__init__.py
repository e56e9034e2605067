"""Importers of real 3D scene annotations: SUN RGB-D 3D boxes, the NYUD2 labeled set, Guo-Hoiem NYUCAD.

Each ``import_*`` function converts a whole source (a batch), goes on past bad items and returns an
:class:`ImportReport` saying what was converted and what was skipped, and why. See docs/importers.md.
The modules import lazily what only they need (h5py for NYUD2, the HHA encoder for the real set).
"""

from ._common import ImportReport
from .nyucad import import_nyucad, scene_from_nyucad
from .nyud2 import import_nyud2
from .sunrgbd import CLASS_MAP as SUNRGBD_CLASS_MAP
from .sunrgbd import import_sunrgbd, scene_from_text

__all__ = [
    "SUNRGBD_CLASS_MAP",
    "ImportReport",
    "import_nyucad",
    "import_nyud2",
    "import_sunrgbd",
    "scene_from_nyucad",
    "scene_from_text",
]
