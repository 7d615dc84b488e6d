"""One run on the host: the loop, inputs, evaluation, metrics, logging, plots, memory and compile cache."""
