"""Networks, losses, the plain-PyTorch trainer and versioned checkpoints."""
