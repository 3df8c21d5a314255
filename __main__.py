"""``python -m facts``: the same as the ``facts`` console script."""

from facts.cli import main

raise SystemExit(main())
