"""``python -m smpc_cli``: the ``smpc`` console script without the installed entry point."""

from smpc_cli import main

raise SystemExit(main())
