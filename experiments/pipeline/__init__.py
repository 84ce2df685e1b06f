"""Run plumbing: shared vocabulary, specs, file layouts, checkpoints, tracking."""
