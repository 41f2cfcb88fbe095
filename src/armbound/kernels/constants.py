"""Constants the NumPy path (armbound.control) and the kernels share, so that neither copies a
literal: this module imports nothing, so importing it loads no numba. numba freezes these values
into the compiled kernels; a change here makes the kernels recompile (see
:mod:`armbound.kernels`)."""

#: Below this |z| the Taylor series of A(z) / k = ln(cosh z) / tanh z (eq. 18) and of its
#: derivative is used: its truncation error is below 1e-22 relative, where the closed form loses
#: digits to cancellation.
SERIES_THRESHOLD = 1e-4
