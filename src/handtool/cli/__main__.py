"""``python -m handtool.cli``: the same as the ``handtool`` command."""

from . import main

raise SystemExit(main())
