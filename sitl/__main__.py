"""``python -m sitl``: the SITL stub (see ``sitl.cli``)."""

from sitl.cli import main

raise SystemExit(main())
