"""The DanY model: the pose VQ-VAE, the two diffusion networks, sampling, guidance and lambda."""
