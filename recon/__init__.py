"""facerecon's reconstruction library.

Numba's parallel filters and Open3D's TSDF and k-NN run on OpenMP thread pools. By default their
idle threads spin for a while after each parallel region and take the cores from whichever runs
next; ``OMP_WAIT_POLICY=PASSIVE`` lets them sleep. Set here, before either library loads (a value
the user set is kept). Measured on the benchmark (2 cores, alternating runs): TSDF integration
6.16 / 5.76 / 6.41 ms per frame spinning, 5.60 / 5.35 / 5.75 ms passive; tracking 33.1 ms per
frame spinning, 31.7 ms passive (3 recordings x 3 runs each).
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
