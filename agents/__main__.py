"""``python -m nsmooth.agents``: the ``nsmooth`` command line (:func:`nsmooth.agents.cli.main`)."""

from nsmooth.agents.cli import main

raise SystemExit(main())
