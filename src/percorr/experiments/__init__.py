"""Experiments: scenario grid, batched runner, metrics, tables, figures, benchmarks."""
