"""``python -m coagents.comdp``: see :mod:`coagents.comdp.apca_demo`."""

from coagents.comdp.apca_demo import main

raise SystemExit(main())
