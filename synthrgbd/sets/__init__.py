"""The on-disk RGB-D set format ``synthrgbd.set/1`` (docs/set-format.md), owned here.

* :mod:`.format`: the format tag, kinds, splits and file names;
* :mod:`.schema`: its JSON Schema and :func:`validate_set`;
* :mod:`.writer`: the one atomic frame writer (:func:`frame_files`, :func:`write_frame`) and the
  resume check (:func:`frame_complete`);
* :mod:`.index`: the one assembler of ``annotations.json`` and ``manifest.json`` (:func:`write_index`);
* :mod:`.reader`: :class:`RGBDSet` (generated and real sets alike), splits, ratio mixing.

Generated sets (:mod:`synthrgbd.generate`), imported real sets (the NYUD2 importer) and the test
fixtures are all written through this package.
"""

from .format import FORMAT, IMAGE_FILES, KINDS, SPLITS
from .index import coco_categories, write_index
from .reader import FrameRecord, RGBDSet, mix_frames, read_png
from .schema import schema_errors, validate_set
from .writer import (
    annotation_records,
    frame_complete,
    frame_files,
    frame_record,
    write_failed_view,
    write_frame,
)


def open_set(root, split_file=None) -> RGBDSet:
    """Open the set folder ``root`` (see :class:`RGBDSet`)."""
    return RGBDSet(root, split_file=split_file)


__all__ = [
    "FORMAT",
    "IMAGE_FILES",
    "KINDS",
    "SPLITS",
    "FrameRecord",
    "RGBDSet",
    "annotation_records",
    "coco_categories",
    "frame_complete",
    "frame_files",
    "frame_record",
    "mix_frames",
    "open_set",
    "read_png",
    "schema_errors",
    "validate_set",
    "write_failed_view",
    "write_frame",
    "write_index",
]
