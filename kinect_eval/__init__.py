"""kinect-eval: accuracy of depth-camera skeletons against motion capture, and their fusion.

Array convention (stated once, used everywhere)
-----------------------------------------------
* Time first: a trajectory of ``J`` points over ``N`` frames is an array of shape ``(N, J, 3)``.
* Positions are in **metres**, as float64; angles in radians; time in seconds.
* A missing sample is NaN (all three coordinates). Masks of shape ``(N, J)`` are boolean.
* Names carry units when they are not obvious: ``positions_m``, ``time_s``, ``rate_hz``.
* Joints are named by the canonical names of :mod:`kinect_eval.joints`; each sensor layout maps
  its SDK joints onto them.

Only :mod:`kinect_eval.io` touches files, only :mod:`kinect_eval.kinematics` imports pinocchio,
only :mod:`kinect_eval.report` imports matplotlib. Errors a user can cause derive from
:class:`kinect_eval.errors.KinectEvalError`.
"""

__version__ = "0.1.0"
