"""Search and scale: falsification with VerifAI's samplers, the severity map, the STL robustness
of a run, and the local and Ray backends that run batches of scenarios."""
