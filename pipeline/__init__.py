"""facerecon's command line, recording I/O, runs, exports and benchmarks."""

import recon  # noqa: F401  (first: sets the OpenMP wait policy before Open3D / numba load)
