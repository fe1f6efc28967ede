"""``nsmooth compare`` and ``nsmooth evaluate``: every policy on each plant's paper scenario, the
tables and the paper's figures."""
