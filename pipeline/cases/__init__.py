"""Case studies built on the engine: the paper's Table 2 and the weak/strong regime map."""

__all__: list[str] = []  # the case modules are imported by name (pipeline.cases.table2)
