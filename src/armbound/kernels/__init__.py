"""Compiled kernels (numba): the closed loop's right-hand sides and the sampled-data step
(:mod:`.loop`), and the RODAS4 stages of the implicit engine (:mod:`.rosenbrock`). They are the
production path of the fast and implicit engines and of the sampled controller; they never import
pinocchio (the plant's dynamics are passed in as arrays)."""
