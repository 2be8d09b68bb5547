"""Nonlinear simulation: scenarios (:mod:`.scenarios`), the compiled kernel (:mod:`.kernel`, with the
six-state plant as the integrator evaluates it, :mod:`.core_plant`, and its factorizations,
:mod:`.linalg`), the closed loop (:mod:`.closed_loop`)."""
