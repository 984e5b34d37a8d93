"""The learned models: the attribute strength model, relabelling, planning data, the diffusion model, its samplers and the inverse dynamics model."""
