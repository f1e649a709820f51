"""``python -m hydrotwin``: the ``hydrotwin`` command."""

from hydrotwin.adapters.cli.main import main

raise SystemExit(main())
