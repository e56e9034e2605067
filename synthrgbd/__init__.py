"""synthrgbd: synthetic RGB-D training data (Gupta et al., ECCV 2014, data side).

Conventions: metres; world +z up with the floor at z = 0; OpenCV camera frame; poses are 4x4
camera-to-world; depth is float32 z-depth with 0 = missing. See docs/architecture.md.
"""

__version__ = "0.1.0"
