"""Descriptor matching: nearest neighbours, ratio test, forward/reverse counts, scores."""
