"""Case studies built on the engine: the paper's Table 2 and the weak/strong regime map."""
