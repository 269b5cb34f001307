//! Driver inputs over time (sine, chirp, step), evaluated without allocation.
