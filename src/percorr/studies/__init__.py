"""Studies beyond the paper's experiment: the Definition 2 audit, small systems on which
Theorem 1 is checked exactly, comparisons of contract estimators, the BNN collapse diagnosis."""
