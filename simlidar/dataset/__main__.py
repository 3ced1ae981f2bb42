"""``python -m simlidar.dataset info|merge|export``: see ``simlidar.dataset.cli``."""
from simlidar.dataset import main

raise SystemExit(main())
