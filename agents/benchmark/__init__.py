"""``nsmooth benchmark``: every contender on every scenario of a suite, the leaderboards."""
