"""INTERACTION-format readers, control estimation and pair extraction (the ingest stage)."""
