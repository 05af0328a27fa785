"""The embedded service on every core: processes that share the drives by their ids' hash
(:mod:`.supervisor` starts them, :mod:`.mesh` connects them, :mod:`.route` routes)."""
