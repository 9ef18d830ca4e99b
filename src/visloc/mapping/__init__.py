"""Map building: ingest -> features -> places -> store."""
