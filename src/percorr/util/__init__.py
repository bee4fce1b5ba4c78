"""Small helpers every layer may use: file writing (one JSON convention, atomic writes),
progress bars, thread limits."""
