"""Sweeps (the layer above sim, below store): ``config`` (validated TOML, the typed resolved config),
``grid`` (shards), ``plan_tier``, ``runner`` (tiers -> rows), ``devices``, ``backends`` (local, ray),
``replay`` and ``single`` (one push, for ``mjxfall plan``). Nothing here imports the store or the report."""
