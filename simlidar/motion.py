"""Kept import path and command: the Motion record lives in ``simlidar.motions.record``, AMASS
import in ``simlidar.motions.amass``, and ``python -m simlidar.motion preview ...`` runs
``simlidar.motions.cli`` (the same as ``python -m simlidar.motions preview ...``)."""
from simlidar.motions.amass import load_amass
from simlidar.motions.cli import main
from simlidar.motions.record import Motion

__all__ = ["Motion", "load_amass", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
