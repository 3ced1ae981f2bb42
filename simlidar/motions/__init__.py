"""Motion: the ``Motion`` record, AMASS import and the procedural library (the default motion source).

    >>> from simlidar import motions
    >>> m = motions.make("walk", np.random.default_rng(0), speed=1.4, duration=4.0)

Every action is planned on the default body's skeleton (`simlidar.body.load_body()`, with
the given betas), so its feet meet the ground of that mesh: feet planted at z = 0 while
they bear weight, stance feet fixed in the world, the root carried by the legs at the
requested speed. All randomness comes from the passed generator: the same seed gives the
same motion.

Actions: locomotion (walk, jog, run, walk_curve, side_step, walk_backward, turn_in_place;
`speed` in m/s), whole body (idle, jump, squat, bend_pick_up, kick), upper body (wave,
punch, arm_stretch) and `mix`, a random sequence of the others with smooth transitions.

The package: ``record`` (``Motion``), ``amass`` (``load_amass``), ``library`` (``make``),
``actions`` (one action planned), ``mix``, the planners (``rig``, ``solver``, ``steps``, ``gait``,
``standing``, ``gestures``, ``upper``), ``preview`` (pictures) and ``cli`` / ``__main__``
(``python -m simlidar.motions preview ACTION --out FILE.gif|png``; ``python -m simlidar.motion``
still works). Submodules import each other by their own paths, never through this file.
"""
from simlidar.motions.actions import ACTIONS, DEFAULT_DURATION, LOCOMOTION
from simlidar.motions.amass import load_amass
from simlidar.motions.library import make
from simlidar.motions.record import Motion
from simlidar.motions.rig import Rig

__all__ = ["ACTIONS", "DEFAULT_DURATION", "LOCOMOTION", "Motion", "Rig", "load_amass", "make"]
