"""Training: pair data, code windows, the shared loop and the three stages."""
