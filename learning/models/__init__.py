"""The learned models (the attribute strength model, the diffusion model and its samplers, the inverse dynamics model; each trained by its ``train_*`` module), relabelling and planning data."""
