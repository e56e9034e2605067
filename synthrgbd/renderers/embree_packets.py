"""The old import path of :mod:`synthrgbd.embree_packets`: the Embree 4 packet tracer is a primitive
below the scene layer now (the viewpoint sampler's placement policy casts rays with it too), and this
name is the same module object."""

import sys

from .. import embree_packets as _tracer

sys.modules[__name__] = _tracer
