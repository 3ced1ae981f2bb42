"""``python -m simlidar.dataset info|merge|export``: see ``simlidar.dataset.cli``."""
from simlidar.dataset.cli import main

raise SystemExit(main())
