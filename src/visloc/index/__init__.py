"""Indexing stages: visual vocabularies, inverted indexes, codebooks."""
