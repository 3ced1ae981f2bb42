"""``python -m simlidar.motions preview ACTION --out FILE``: see ``simlidar.motions.cli``."""
from simlidar.motions.cli import main

raise SystemExit(main())
