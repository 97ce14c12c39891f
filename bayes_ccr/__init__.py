"""bayes-ccr."""
