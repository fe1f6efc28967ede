"""What every wing of :mod:`nsmooth.agents` shares: the contenders, the statistics, output folders
and figures, option parsing, the backends that run work in parallel. Imports no wing."""
