"""``python -m actionbind``: the same command line as the ``actionbind`` script."""

from actionbind.cli import main

raise SystemExit(main())
