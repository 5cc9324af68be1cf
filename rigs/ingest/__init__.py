"""The ingest stage: raw recordings -> one MCAP archive each, streamed."""
