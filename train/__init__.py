"""Training entry points for nlosnet models on a CPU."""
