"""The graspmap application: CLI, acquisition -> mapping pipeline, Rerun streaming."""

import os

# numpy's and scipy's OpenBLAS run a large enough product on a thread per core and leave those
# threads spinning for a while after it. graspmap's matrices are small (thousands of rows by a few
# columns): the spinning only takes the other core from the work (a fifth of the CPU time of
# `graspmap map` on 1 M samples). It must be set before numpy is imported; a value already set wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
