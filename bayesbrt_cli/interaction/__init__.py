"""INTERACTION-format recordings and maps: the reader, control estimation, pair
extraction, map matching and the per-file transform that ``stages.ingest`` runs."""
