"""The paper's experiment in percorr's own world: the scenario grid, the batched closed loop and
its observers (h*, h, h corrected), data collection, the invariant set's computation, the
evaluation, Tables I-II, the figures, the report and ``percorr reproduce``."""
