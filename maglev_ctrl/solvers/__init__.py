"""The solvers of the one model: the Newmark-consistent collocation step (compiled), the
route of the magnets over the spans, the IDAS reference, :func:`simulate`, and the
closed-form moving-force check. Imports ``physics`` and the base modules only."""
