"""Regenerating the paper's figures, table and claims with the batched engine (see __main__)."""
