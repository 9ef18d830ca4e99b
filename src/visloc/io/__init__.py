"""Image decoding and dataset readers."""
