"""The HTTP service (FastAPI): decode and validate an upload, call the same Localizer as the
CLI, return its JSON."""
