"""Infrastructure every stage uses: atomic file writes, checkpoints and their configs, torch devices and generators."""
