"""``python -m simlidar.preview``: see ``simlidar.preview``.

The command's entry lives here, not under ``if __name__ == "__main__"`` in the package: run that
way the module would be a second copy, ``__main__``, whose classes are not ``simlidar.preview``'s
(isinstance checks and pickling to workers would fail), and importing its own name to avoid that
made the module import itself.
"""
from simlidar.preview import main

raise SystemExit(main())
