"""Run plumbing: vocabulary, specs, stages and keys, file layouts, checkpoints, tracking."""
