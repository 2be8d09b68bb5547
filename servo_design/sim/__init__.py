"""Nonlinear simulation: scenarios (:mod:`.scenarios`), the compiled kernel, the closed loop (:mod:`.closed_loop`)."""
