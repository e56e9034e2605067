"""One module per CLI verb (see :mod:`synthrgbd.cli`)."""
