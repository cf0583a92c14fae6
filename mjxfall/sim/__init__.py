"""MJX validation: pass 1 (the baseline), pass 2 (the plan executed), the controller, outcomes, the oracle.

Importing it puts the deadlock-free vmap rule on batched LAPACK calls
(:mod:`mjxfall.sim.lapack_guard`): every MJX step factorises matrices, and on
a CPU with fewer than four cores jaxlib's own split of those calls can hang.
"""

from mjxfall.sim import lapack_guard

lapack_guard.install()
