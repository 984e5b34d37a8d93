"""Infrastructure every stage uses: atomic file writes, checkpoints and their configs, the training loop, plots, torch devices and generators, NAME=VALUE command-line settings."""
