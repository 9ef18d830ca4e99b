"""Evaluation: leave-one-out, query sets, map size; plots and an HTML report."""
