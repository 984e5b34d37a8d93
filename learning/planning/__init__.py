"""AlignDiff planning: the planner over the diffusion model, and a live run steered while it plays."""
