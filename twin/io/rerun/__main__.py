"""``python -m twin.io.rerun repair FILE [OUT]`` / ``python -m twin.io.rerun verify FILE``."""

from twin.io.rerun.repair import main

raise SystemExit(main())
