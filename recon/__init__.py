"""recon: shared core (fields, extraction, post-processing, IO) and the `recon` CLI."""
