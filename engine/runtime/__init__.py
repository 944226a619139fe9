"""Running the model: the causal stream engine, its controls, offline generation and compute benchmarks."""
