"""`python -m hardware_bridge` is the `hardware_bridge` command."""

from hardware_bridge.cli import main

raise SystemExit(main())
