"""``python -m agents``: the ``nsmooth`` command line (:func:`agents.cli.main`)."""

from .cli import main

raise SystemExit(main())
